"""Gait of the shipped prior, side by side in one process: what "Motion that walks" targets.

    .venv/bin/python bench/gait.py [--samples 100] [--frames 120] [--prior PATH [--prior PATH2 ...]]
        [--prompt P ...] [--guidance G ...] [--eta E ...] [--guide-weight W ...] [--unconstrained-only]

1. ``--samples`` unconstrained samples of "a person walks forward" (or each ``--prompt``, at each
   ``--guidance``): planted-foot fraction,
   steps per second and median speed (median over samples and the share of samples with frozen
   legs), the way ``../shared/tools/gait.py`` measures them.
2. The root imposed on straight lines at 0.6 / 0.9 / 1.2 / 1.5 m/s (root control, 8 samples
   each): steps per second (should rise with speed), planted fraction, and the skating ratio as
   OmniControl defines it, raw and after the foot-lock pass.
3. The same lines with a footstep plan as well (:mod:`mi_msdi.planning.footsteps`; the feet's
   feature channels inpainted while sampling, what ``mi-msdi generate`` does): the sampled motion
   as decoded (no foot-lock pass), and after the footstep-following pass.
The corpus's own walking segments go through the measurements of 1., for reference. With several
``--prior``, every table has a row per prior (same seeds, same process); with several
``--hold-feet`` (m; 0: off; default: 0 and ``HOLD_FEET``, generate's), a row per value too: the feet held in
contact at every denoising step (:mod:`mi_msdi.prior.contact`).
Prints markdown tables; paste them into bench/RESULTS.md with the command.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import mi_msdi  # noqa: E402

mi_msdi.init()  # Dr.Jit, Mitsuba and the plugins
from mi_msdi.body import features as hml  # noqa: E402
from mi_msdi.body.models import MannequinBody  # noqa: E402
from mi_msdi.body.motion import FPS, joint_positions  # noqa: E402
from mi_msdi.metrics import motion as M  # noqa: E402
from mi_msdi.metrics.evaluate import gait_figures  # noqa: E402
from mi_msdi.optimise.footlock import follow_footsteps, foot_lock  # noqa: E402
from mi_msdi.stages.feet import feet_control, footstep_options  # noqa: E402
from mi_msdi.planning.footsteps import plan_footsteps  # noqa: E402
from mi_msdi.prior.load import load_prior  # noqa: E402
from mi_msdi.prior.contact import FootHold  # noqa: E402
from mi_msdi.prior.prior import HOLD_FEET, RootControl, SampleOptions, line_path  # noqa: E402


SPEEDS = (0.6, 0.9, 1.2, 1.5)  # m/s of the straight lines
RUN = (3.0, "a person runs forward")  # and a run, with root and footsteps imposed (what "run past the sofa" samples)


def table(rows: list[dict], cols: list[str]) -> str:
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        out.append("| " + " | ".join(f"{r[c]:.3g}" if isinstance(r[c], float) else str(r[c]) for c in cols) + " |")
    return "\n".join(out)


def summarise(figs: list[dict]) -> dict:
    med = lambda k: float(np.nanmedian([f[k] for f in figs]))  # noqa: E731
    q1, q3 = np.nanpercentile([f["median_speed"] for f in figs], [25, 75])
    moving = np.array([f.get("moving", np.nan) for f in figs])
    return {
        "planted": med("planted"),
        "steps/s": med("steps_per_s"),
        "speed m/s": med("median_speed"),
        "speed q1-q3": f"{q1:.2f}-{q3:.2f}",
        "moving": float(np.median(moving)),
        "mostly still": float(np.mean(moving < 0.5)),
        "skating (OmniControl)": med("skating_omnicontrol"),
        "frozen": float(np.mean([f["frozen_legs"] for f in figs])),
    }


def figures(Xs, body, lock: bool = False) -> list[dict]:
    out = []
    for X in Xs:
        if lock:
            with torch.no_grad():
                c = hml.motion_to_features(X, body)[:, hml.CONTACTS][:, [0, 2]] > 0.5
            X = foot_lock(X, body, c)
        J = joint_positions(X, body)
        moving = M.gait(J)["moving_frames"] / max(len(X) - 1, 1)
        out.append({**gait_figures(X, body, J), "moving": moving})
    return out


def measure(prior, body, args, hold_feet: float) -> dict[str, list[dict]]:
    """The three measurements of the module docstring for one prior: rows per table."""
    k = prior.skeleton_scale(body)  # plans are scaled to the prior's skeleton (1 for ours)
    hold = FootHold(hold_feet, prior.foot_rest_heights(body)) if hold_feet > 0 else None

    def motions(f):
        return [prior.decode(fi, body, fit_iters=60) for fi in f]

    # 1. unconstrained
    free = []
    for prompt in args.prompt or ["a person walks forward"]:
        for g in args.guidance or [SampleOptions.guidance]:
            for eta in args.eta or [0.0]:
                f = torch.cat(
                    [
                        prior.sample_features(
                            prompt,
                            args.frames,
                            n=min(25, args.samples - s),
                            steps=args.steps,
                            seed=s,
                            hold=hold,
                            guidance=g,
                            eta=eta,
                        )
                        for s in range(0, args.samples, 25)
                    ]
                )
                free.append(
                    {
                        "what": f"{args.samples} samples, '{prompt}', {args.frames} frames",
                        "guidance": g,
                        "eta": eta,
                        **summarise(figures(motions(f), body)),
                    }
                )
    if args.unconstrained_only:
        return {"unconstrained": free, "root": [], "footsteps": []}
    # 2. root imposed on straight lines
    root = []
    for speed in SPEEDS:
        ctrl = RootControl.line(args.frames, speed).scaled(k)
        f = prior.sample_features(
            "a person walks forward", args.frames, n=8, steps=args.steps, control=ctrl, seed=1, hold=hold
        )
        Xs = motions(f)
        raw, locked = summarise(figures(Xs, body)), summarise(figures(Xs, body, lock=True))
        root.append(
            {
                "speed m/s": speed,
                "steps/s": raw["steps/s"],
                "planted": raw["planted"],
                "skating raw": raw["skating (OmniControl)"],
                "skating locked": locked["skating (OmniControl)"],
                "planted locked": locked["planted"],
                "measured speed": raw["speed m/s"],
            }
        )
    # 3. root and footsteps imposed
    feet = []
    standing = float(body.rest_joints()[0, 1]) + body.floor_offset()
    for speed, prompt in [(v, "a person walks forward") for v in SPEEDS] + [RUN]:
        pelvis, heading = line_path(args.frames, speed)
        fs = plan_footsteps(pelvis, heading, FPS, footstep_options(body))
        f = prior.sample_features(
            prompt,
            args.frames,
            n=8,
            steps=args.steps,
            seed=1,
            control=RootControl.from_path(pelvis, heading).scaled(k),
            joints=feet_control(fs, pelvis, heading).scaled(k),
            hold=hold,
        )
        Xs = motions(f)
        plan = [torch.as_tensor(a) for a in (fs.ankle, fs.toe, fs.weight)]
        raw = summarise(figures(Xs, body))
        followed = [follow_footsteps(X, body, *plan, stance=torch.as_tensor(fs.stance)) for X in Xs]
        fol = summarise([gait_figures(Y, body) for Y in followed])
        dip = np.median([standing - float(joint_positions(Y, body)[:, 0, 1].min()) for Y in followed])
        feet.append(
            {
                "prompt": prompt,
                "speed m/s": speed,
                "plan steps/s (clip)": fs.steps_per_second(FPS),
                "steps/s": raw["steps/s"],
                "planted": raw["planted"],
                "skating raw": raw["skating (OmniControl)"],
                "planted followed": fol["planted"],
                "skating followed": fol["skating (OmniControl)"],
                "pelvis dip followed m": dip,
            }
        )
    return {"unconstrained": free, "root": root, "footsteps": feet}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=100)
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument(
        "--prior",
        action="append",
        default=None,
        help="mi_msdi checkpoint or official MDM model*.pt (args.json beside); repeatable (default: shipped)",
    )
    ap.add_argument("--text-encoder", default=None, help="clip:PATH for official MDM")
    ap.add_argument("--humanml3d-stats", default=None, help="folder with Mean.npy/Std.npy for official MDM")
    ap.add_argument("--corpus", default=os.path.join(ROOT, "data", "corpus.npz"))
    ap.add_argument(
        "--hold-feet",
        type=float,
        action="append",
        default=None,
        help=f"m above standing (0: off); repeatable (default: 0 and {HOLD_FEET})",
    )
    ap.add_argument(
        "--prompt",
        action="append",
        default=None,
        help="prompt of the unconstrained samples; repeatable (default: 'a person walks forward')",
    )
    ap.add_argument(
        "--guidance",
        type=float,
        action="append",
        default=None,
        help=f"classifier-free guidance scale of the unconstrained samples; repeatable (default: {SampleOptions.guidance})",
    )
    ap.add_argument(
        "--eta",
        type=float,
        action="append",
        default=None,
        help="sampler noise of the unconstrained samples (0: DDIM, 1: DDPM-like); repeatable (default: 0)",
    )
    ap.add_argument(
        "--guide-weight",
        type=float,
        action="append",
        default=None,
        help="autoguidance weight of mi_msdi checkpoints (1: off); repeatable (default: the checkpoint's)",
    )
    ap.add_argument("--unconstrained-only", action="store_true", help="only table 1 (and the corpus row)")
    args = ap.parse_args(argv)
    torch.set_num_threads(2)
    body = MannequinBody()
    t0 = time.time()
    tables = {"unconstrained": [], "root": [], "footsteps": []}
    for path in args.prior or [None]:
        for gw in args.guide_weight or [None]:
            prior = load_prior(path, args.text_encoder, args.humanml3d_stats, guide_weight=gw)
            name = (os.path.relpath(path) if path else "shipped") + ("" if gw is None else f", autoguidance {gw:g}")
            for h in args.hold_feet or [0.0, HOLD_FEET]:
                for key, rows in measure(prior, body, args, h).items():
                    tables[key] += [{"prior": name, "hold feet m": h, **r} for r in rows]
    if os.path.isfile(args.corpus):
        d = np.load(args.corpus)
        texts, lengths = d["texts"], d["lengths"]  # an npz decompresses an array at every access
        walk = [i for i, t in enumerate(texts) if "a person walks forward" in t.split("|") and lengths[i] >= 80][:100]
        X_all = d["X"]
        Xs = [torch.from_numpy(X_all[i][: lengths[i]]) for i in walk]
        tables["unconstrained"].append(
            {
                "prior": "-",
                "hold feet m": "-",
                "guidance": "-",
                "eta": "-",
                "what": f"corpus: {len(Xs)} segments captioned 'a person walks forward'",
                **summarise(figures(Xs, body)),
            }
        )
    print("## Unconstrained walking\n")
    print(
        table(
            tables["unconstrained"],
            [
                "prior",
                "hold feet m",
                "what",
                "guidance",
                "eta",
                "planted",
                "steps/s",
                "speed m/s",
                "speed q1-q3",
                "moving",
                "mostly still",
                "skating (OmniControl)",
                "frozen",
            ],
        )
    )
    if args.unconstrained_only:
        print(f"\n({time.time() - t0:.0f} s, {torch.get_num_threads()} threads)")
        return 0
    print("\n## Root imposed on a straight line (8 samples per speed)\n")
    print(
        table(
            tables["root"],
            [
                "prior",
                "hold feet m",
                "speed m/s",
                "measured speed",
                "steps/s",
                "planted",
                "skating raw",
                "skating locked",
                "planted locked",
            ],
        )
    )
    print(
        "\n## Root and footsteps imposed on a straight line (8 samples per speed; 'followed': after the final\n"
        "pass puts the feet on the plan, 'pelvis dip': how far below standing it takes the pelvis, median)\n"
    )
    print(
        table(
            tables["footsteps"],
            [
                "prior",
                "hold feet m",
                "prompt",
                "speed m/s",
                "plan steps/s (clip)",
                "steps/s",
                "planted",
                "skating raw",
                "planted followed",
                "skating followed",
                "pelvis dip followed m",
            ],
        )
    )
    print(f"\n({time.time() - t0:.0f} s, {torch.get_num_threads()} threads)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
