"""Stick-figure side views of the prior alone on the activities of issue #37: what its tables mean.

    .venv/bin/python bench/activity_sheets.py --priors OLD.pt mi_msdi/data/prior.pt [--seeds 0 1] [--prompts P ...] [--out sheets.png]

For each prompt (sit down, stand up, climb onto a box, jump forward, walk forward) and checkpoint:
`sample PROMPT --frames 120` as `mi-msdi sample` draws it (the foot hold on, no root imposed), the
skeleton from the side (Z forward, Y up) every sixth frame, spread along Z by frame so that a
motion in place stays readable, every thirtieth frame darker; the title gives the pelvis height at
the start and end and the lower foot's highest lift (the reviewers' pose.py figures).
"""

from __future__ import annotations

import argparse
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "..", "shared", "tools"))

from pose import figures  # noqa: E402

from mi_msdi.body.models import MannequinBody  # noqa: E402
from mi_msdi.metrics.evaluate import joint_positions  # noqa: E402
from mi_msdi.prior.load import load_prior  # noqa: E402
from mi_msdi.prior.prior import SampleOptions  # noqa: E402
from side_views import draw_skeletons  # noqa: E402  (bench/)

PROMPTS = (
    "a person sits down on a chair",
    "a person stands up from a chair",
    "a person climbs onto a box",
    "a person jumps forward",
    "a person walks forward",
)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--priors", nargs="+", default=[None], help="checkpoints (default: the shipped prior)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--prompts", nargs="+", default=list(PROMPTS))
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--out", default="out/activity_sheets.png")
    a = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    body = MannequinBody()
    rows = [(text, seed) for text in a.prompts for seed in a.seeds]
    fig, axes = plt.subplots(len(rows), len(a.priors), figsize=(9 * len(a.priors), 2.4 * len(rows)), squeeze=False)
    for col, path in enumerate(a.priors):
        prior = load_prior(path, None, None)
        for row, (text, seed) in enumerate(rows):
            X = prior.sample(text, a.frames, n=1, seed=seed, body=body, hold_feet=SampleOptions.hold_feet)[0]
            J = joint_positions(X, body).numpy()
            f = figures(J)
            ax = axes[row, col]
            draw_skeletons(ax, J, every=6, dark_every=30, spread=0.06)
            ax.axhline(0.0, color="gray", lw=0.5)
            ax.set_aspect("equal")
            ax.set_ylim(-0.05, 2.3)
            ax.set_yticks([0, 1, 2])
            ax.set_title(
                f"{os.path.basename(path or 'shipped')}: {text!r} (seed {seed}): pelvis "
                f"{J[0, 0, 1]:.2f} -> {J[-1, 0, 1]:.2f} m, lower foot up {f['feet_airborne']:.2f} m",
                fontsize=8,
            )
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    fig.savefig(a.out, dpi=65)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
