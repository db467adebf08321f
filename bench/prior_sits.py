"""Why the prior alone does not sit down: the pelvis height over a 120-frame "sits down" sample
with classifier-free guidance and autoguidance on and off; the same with the root's first 10 frames
given (standing still; seated for "stands up": whether the network goes on from a start state, as
`train-prior --p-known-start` trains it to); and the seams of a long root-only walk (windows
stitched by inpainting) with its gait (no footstep plan: how much the prior itself slides).
Prints three tables; no timing.

    .venv/bin/python bench/prior_sits.py [--prior PATH] [--seeds 0 1]
"""

from __future__ import annotations

import argparse
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mi_msdi.body import features as hml  # noqa: E402
from mi_msdi.body.models import MannequinBody  # noqa: E402
from mi_msdi.body.motion import joint_positions  # noqa: E402
from mi_msdi.metrics.evaluate import gait_figures  # noqa: E402
from mi_msdi.prior.contact import FootHold  # noqa: E402
from mi_msdi.prior.prior import HOLD_FEET, MotionPrior, RootControl  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--prior", default=None, help="checkpoint (default: the shipped one)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    args = ap.parse_args()
    torch.set_num_threads(2)
    prior, body = MotionPrior.load(args.prior), MannequinBody()
    auto = prior.guide_weight

    print("| autoguidance | CFG | seed | pelvis height every 12 frames (m) |\n|---|---|---|---|")
    for gw in (1.0, auto):
        prior.guide_weight = gw
        for cfg in (1.0, 2.5):
            for seed in args.seeds:
                X = prior.sample("a person sits down on a chair", frames=120, seed=seed, body=body, guidance=cfg)[0]
                h = joint_positions(X, body)[:, 0, 1].numpy()
                print(f"| {gw:g} | {cfg:g} | {seed} | " + " ".join(f"{v:.2f}" for v in h[::12]) + " |")
    prior.guide_weight = auto

    print("\n| prompt | start given (first 10 frames) | seed | pelvis height every 12 frames (m) |\n|---|---|---|---|")
    standing = float(body.rest_joints()[0, 1]) + body.floor_offset()
    for prompt, start in (
        ("a person sits down on a chair", standing),
        ("a person stands up from a chair", 0.45 + body.seat_offset()),
    ):
        value, mask = torch.zeros(120, 4), torch.zeros(120, 4)
        value[:, 3], mask[:10] = start, 1.0  # still, at that pelvis height
        for seed in args.seeds:
            X = prior.sample(prompt, frames=120, seed=seed, body=body, control=RootControl(value, mask))[0]
            h = joint_positions(X, body)[:, 0, 1].numpy()
            print(f"| {prompt} | {start:.2f} m | {seed} | " + " ".join(f"{v:.2f}" for v in h[::12]) + " |")

    print(
        "\n| seed | lowest root height (m) | largest joint step in a frame (m), at frame | planted | OmniControl skating |"
        "\n|---|---|---|---|---|"
    )
    for seed in args.seeds:  # 300 frames at 1.2 m/s: two windows of 196 frames
        hold = FootHold(HOLD_FEET, prior.foot_rest_heights(body))
        f = prior.sample_features(
            "a person walks forward", 300, seed=seed, steps=20, control=RootControl.line(300, 1.2), hold=hold
        )[0]
        J = hml.recover_joints(f)
        step = (J[1:] - J[:-1]).norm(dim=-1).max(-1).values
        g = gait_figures(hml.features_to_motion(f, body, fit_iters=60), body)
        print(
            f"| {seed} | {float(f[:, 3].min()):.2f} | {float(step.max()):.3f} at {int(step.argmax())} | "
            f"{g['planted']:.2f} | {g['skating_omnicontrol']:.3f} |"
        )


if __name__ == "__main__":
    main()
