"""Classifier-free guidance limited to an interval of timesteps, on the prior alone: how many of 8
samples (seeds 0-7 in one batch, 120 frames) of each prompt meet issue #37's bar, for each setting
side by side. Figures from the reviewers' ../shared/tools/pose.py on the joints recovered from the
sampled features (no body fit, no foot hold: the network's own motion).

    .venv/bin/python bench/guidance_interval.py --prior mi_msdi/data/prior.pt --max-t 999 700 600 400

Also prints, per prompt, the denoiser's x̂0 pelvis height at t = 999 from pure noise (mean over the
8 seeds, every 20th frame; the network that samples there: a prior's high-noise expert where it has
one; without autoguidance or classifier-free guidance): where the course of a motion is decided.

    .venv/bin/python bench/guidance_interval.py --prior P --x0-only
"""

from __future__ import annotations

import argparse
import os
import sys

import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "..", "shared", "tools"))

from pose import figures  # noqa: E402

from mi_msdi.body import features as hml  # noqa: E402
from mi_msdi.prior.diffusion import sample  # noqa: E402
from mi_msdi.prior.prior import MotionPrior  # noqa: E402

N, FRAMES = 8, 120
BARS = {  # prompt: (label, test of pose.py's figures)
    "a person walks forward": (
        "walk: elbow <= 35, arm p95 <= 45, twist p95 <= 20",
        lambda f: (
            f["walk_elbow_flex_median"] is not None
            and f["walk_elbow_flex_median"] <= 35
            and f["walk_arm_raise_p95"] <= 45
            and f["twist_p95"] <= 20
        ),
    ),
    "a person sits down on a chair": (
        "sit: pelvis drop >= 0.3, knees end >= 60",
        lambda f: f["pelvis_drop"] >= 0.3 and f["knee_flex_end"] >= 60,
    ),
    "a person stands up from a chair": (
        "stand up: pelvis ends >= 0.3 higher",
        lambda f: f["pelvis_end_rel_start"] >= 0.3,
    ),
    "a person climbs onto a box": ("climb: ends >= 0.25 higher", lambda f: f["pelvis_end_rel_start"] >= 0.25),
    "a person jumps forward": ("jump: lower foot >= 0.08 up", lambda f: f["feet_airborne"] >= 0.08),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--prior", default=os.path.join(ROOT, "mi_msdi", "data", "prior.pt"))
    ap.add_argument(
        "--max-t",
        type=int,
        nargs="+",
        default=[999, 700, 600, 400],
        help="guidance only at timesteps <= each of these (999: every step)",
    )
    ap.add_argument("--guidance", type=float, default=2.5)
    ap.add_argument("--x0-only", action="store_true", help="only the x̂0 pelvis heights at t = 999")
    args = ap.parse_args()
    prior = MotionPrior.load(args.prior)
    if args.x0_only:
        return x0_heights(prior)
    print(
        f"{os.path.basename(args.prior)}, guidance {args.guidance:g}, {N} seeds, {FRAMES} frames: samples meeting the bar"
    )
    print("| guidance at t <= | " + " | ".join(label for label, _ in BARS.values()) + " |")
    print("|---|" + "---|" * len(BARS))
    for max_t in args.max_t:
        cells = []
        for text, (_, ok) in BARS.items():
            emb = prior.embed([text] * N)
            x = sample(
                prior.net,
                prior.schedule,
                (N, FRAMES, hml.DIM),
                emb,
                guidance=args.guidance,
                steps=50,
                generator=torch.Generator().manual_seed(0),
                guidance_max_t=max_t,
            )
            J = hml.recover_joints(prior.denormalise(x)).numpy()
            cells.append(f"{sum(bool(ok(figures(j))) for j in J)}/{N}")
        print(f"| {max_t} | " + " | ".join(cells) + " |", flush=True)
    x0_heights(prior)


def x0_heights(prior: MotionPrior) -> None:
    print(
        f"\nx̂0 pelvis height at t = 999 from pure noise (mean of 8 seeds), frames 0, 20, ..., 100 "
        f"({'its high-noise expert' if prior.expert is not None else 'its network'}):"
    )
    prior.guide_weight = 1.0  # the network alone
    net = prior.net.eval()
    for text in BARS:
        x = torch.randn(N, FRAMES, hml.DIM, generator=torch.Generator().manual_seed(0))
        with torch.no_grad():
            y = prior.denormalise(net(x, torch.full((N,), 999), prior.embed([text] * N)))[..., 3].mean(0)
        print(f"  {text}: " + " ".join(f"{v:.2f}" for v in y[::20].tolist()))


if __name__ == "__main__":
    main()
