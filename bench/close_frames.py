"""Close-ups of chosen frames of runs, side and front, one row per run: what a 128-px contact
sheet does not show (a head, an elbow, a foot on a top).

    .venv/bin/python bench/close_frames.py OUT.png --frames 38,45 RUN [RUN ...]

Each RUN is a ``generate`` run folder (its motion.npz, rendered with the run's config.yaml human
and objects); every frame gets two 200 x 260 cameras at 2.2 m aimed at the human's centre, from the
side (+X) and the front (+Z), 8 spp, then the image is quantised to 64 colours.
"""

from __future__ import annotations

import argparse
import os


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out")
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--frames", required=True, help="comma-separated frame numbers")
    a = ap.parse_args(argv)

    import numpy as np
    import torch
    from PIL import Image

    import mi_msdi

    mi_msdi.init()
    from mi_msdi.body.motion import load_motion
    from mi_msdi.pipeline.generate import load_inputs, scene_objects
    from mi_msdi.pipeline.options import load_config
    from mi_msdi.render.cameras import Camera
    from mi_msdi.render.images import to_uint8
    from mi_msdi.render.scene import SceneSpec, build_renderer

    frames = [int(f) for f in a.frames.split(",")]
    rows = []
    for run in a.runs:
        o = load_config(os.path.join(run, "config.yaml"))
        _, _, _, human, _ = load_inputs(o)
        X = load_motion(os.path.join(run, "motion.npz")).X
        row = []
        for f in frames:
            with torch.no_grad():
                m, q, s = human.pose(X[f : f + 1])
            c = m[0].mean(0).numpy()
            cams = [
                Camera((c[0] + 2.2, c[1] + 0.3, c[2]), tuple(c), fov=40, width=200, height=260),
                Camera((c[0], c[1] + 0.3, c[2] + 2.2), tuple(c), fov=40, width=200, height=260),
            ]
            spec = SceneSpec(
                human.posed_cloud(X[f]).detach(), scene_objects(o), width=200, height=260, spp=8, cameras=cams
            )
            R = build_renderer(spec, os.path.join(os.path.dirname(os.path.abspath(a.out)), "close_frames_assets"))
            row += [
                img[..., :3] for img in R.render_views(R.cloud_inputs("human", means=m[0], quats=q[0], scales=s[0]))
            ]
        rows.append(np.concatenate(row, 1))
    img = to_uint8(np.concatenate(rows, 0))
    Image.fromarray(img).quantize(64).save(a.out, optimize=True)
    print(f"wrote {a.out}: frames {frames} of {len(a.runs)} run(s), side and front")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
