"""Which motion stage moves what: the pelvis height (m) at chosen frames after every stage of a
``generate`` job (the job's own list, ``motion_stages``), next to the plan's, in one process.

    .venv/bin/python bench/stage_trace.py "walk to the chair, sit down, then stand up" \
        [--heading] [--prior P] [--stages "move=a person walks forward" "sit=a person sits down on a chair" \
                  "stand_up=a person stands up from a chair"] [--last 40] [--every 8] [--seed 0]

``--stages`` replaces the plan's stages (action=prompt, in order; the actions of
``mi_msdi.planning.plan.STAGE_ACTIONS``) before the trajectory is refined. ``--heading`` adds, per
stage, the body's heading error against the plan (``mi_msdi.metrics.motion.heading_errors``: median,
95th percentile and largest over every frame, degrees). No previews are rendered.
"""

from __future__ import annotations

import argparse
from dataclasses import replace


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("instruction")
    ap.add_argument("--stages", nargs="*", default=None, help="action=prompt, in order")
    ap.add_argument("--last", type=int, default=40, help="trace the last this many frames")
    ap.add_argument("--every", type=int, default=8, help="every k-th of them (and the last frame)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--heading", action="store_true", help="also the heading error after every stage")
    ap.add_argument("--prior", default=None, help="prior checkpoint (default: the shipped one)")
    a = ap.parse_args(argv)

    import torch

    import mi_msdi

    mi_msdi.init()  # Dr.Jit, Mitsuba and the plugins
    import numpy as np

    from mi_msdi.body.motion import joint_positions
    from mi_msdi.metrics.motion import heading_errors
    from mi_msdi.pipeline.generate import GenerateOptions, load_inputs, motion_stages
    from mi_msdi.planning.llm import make_plan
    from mi_msdi.planning.plan import ObjectInfo, SceneDescription, Stage
    from mi_msdi.planning.refine import refine
    from mi_msdi.stages.job import MotionJob

    o = GenerateOptions(a.instruction, seed=a.seed, progress=False, **({"prior": a.prior} if a.prior else {}))
    body, objects, prior, _, _ = load_inputs(o)
    scene = SceneDescription.of_body(o.instruction, [ObjectInfo.from_object(x) for x in objects], body)
    plan = make_plan(scene, o.llm)
    if a.stages is not None:
        plan = replace(plan, stages=[Stage(*s.split("=", 1)) for s in a.stages])
    traj = refine(plan, scene)
    y = traj.pelvis[:, 1]
    frames = list(range(max(0, len(y) - a.last), len(y) - 1, a.every)) + [len(y) - 1]
    print(f"stages: {traj.stage_summary() if traj.stages else 'one prompt: ' + repr(plan.motion_prompt)}")
    extra = " heading error median / p95 / max ° |" if a.heading else ""
    print("| after | " + " | ".join(f"frame {k}" for k in frames) + " |" + extra)
    print("|---|" + "---:|" * (len(frames) + bool(a.heading)))
    print("| plan | " + " | ".join(f"{y[k]:.2f}" for k in frames) + " |" + (" |" if a.heading else ""))
    job = MotionJob(body, objects, traj, prior, log=lambda m: None)
    for stage in motion_stages(o):  # the job's own list, without its run folder (nothing saved)
        stage(job)
        if job.X is not None:
            with torch.no_grad():
                J = joint_positions(job.X, body)
            p = J[:, 0, 1]
            cell = ""
            if a.heading:
                e = heading_errors(J.numpy(), traj.heading[: len(J)])
                cell = f" {np.median(e):.1f} / {np.percentile(e, 95):.1f} / {e.max():.1f} |"
            print(f"| {stage.name} | " + " | ".join(f"{float(p[k]):.2f}" for k in frames) + " |" + cell)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
