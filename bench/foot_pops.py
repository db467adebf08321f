"""Largest per-frame joint displacement of root-imposed samples, with and without the foot hold.

    .venv/bin/python bench/foot_pops.py [--samples 8] [--speeds 0 0.6 1.2]

A walking foot's swing peaks near 2.5x the body's speed (~0.15 m per frame at 1.2 m/s, 20 fps);
much more is a foot snapping from one place to another in a frame. For each imposed speed and
hold setting (speed 0: unconstrained, the prior's own root): the median and max over samples of the largest displacement of any of the 22 joints
between consecutive frames (decoded motion X), and how many frames of all samples exceed 0.3 m.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mi_msdi.body.models import MannequinBody  # noqa: E402
from mi_msdi.body.motion import joint_positions  # noqa: E402
from mi_msdi.prior.contact import FootHold  # noqa: E402
from mi_msdi.prior.prior import HOLD_FEET, MotionPrior, RootControl  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--speeds", type=float, nargs="+", default=[0.6, 1.2], help="m/s of the imposed root (0: none)")
    a = ap.parse_args(argv)
    torch.set_num_threads(2)
    body, prior = MannequinBody(), MotionPrior.load()
    print("| hold feet m | speed m/s | largest joint step, median / max over samples (m) | frames > 0.3 m |")
    print("|---|---|---|---|")
    for h in (0.0, HOLD_FEET):
        hold = FootHold(h, prior.foot_rest_heights(body)) if h > 0 else None
        for v in a.speeds:
            control = RootControl.line(a.frames, v) if v > 0 else None
            f = prior.sample_features(
                "a person walks forward", a.frames, n=a.samples, seed=1, control=control, hold=hold
            )
            steps = []
            for fi in f:
                X = prior.decode(fi, body, fit_iters=60)
                with torch.no_grad():
                    J = joint_positions(X, body)[:, :22]
                steps.append((J[1:] - J[:-1]).norm(dim=-1).amax(-1).numpy())
            big = np.array([s.max() for s in steps])
            print(
                f"| {h:g} | {v:g} | {np.median(big):.2f} / {big.max():.2f} | {int(sum((s > 0.3).sum() for s in steps))} |"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
