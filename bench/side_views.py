"""Stick-figure side views of the prior's samples along a straight line: what the gait tables mean.

    .venv/bin/python bench/side_views.py --speed 1.2 [--hold-feet 0.04] [--samples 4] [--out side.png]

Samples "a person walks forward" with the root imposed on +Z at ``--speed`` m/s (``--speed 0``:
unconstrained), 120 frames, seeds 0.., and draws each sample's skeleton from the side (Z forward,
Y up) every third frame, every fifteenth darker, with the toes' path as dots (blue left, red right).
A planted foot is a point of dots on the floor; a sliding foot leaves a trail along it. The title
of each row gives its gait figures (``mi_msdi.metrics.evaluate.gait_figures``).
"""

from __future__ import annotations

import argparse
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mi_msdi.body import features as hml  # noqa: E402
from mi_msdi.body.models import MannequinBody  # noqa: E402
from mi_msdi.metrics.evaluate import gait_figures, joint_positions  # noqa: E402
from mi_msdi.prior.load import load_prior  # noqa: E402
from mi_msdi.prior.prior import RootControl  # noqa: E402

COLOURS = ("r", "b", "k", "m", "g")  # right leg, left leg, spine, left arm, right arm (KINEMATIC_CHAIN)


def draw_skeletons(ax, J, every: int, dark_every: int, spread: float = 0.0) -> None:
    """Side view (Z forward, Y up) of joints J (N,22,3) every ``every``-th frame, every
    ``dark_every``-th darker; ``spread`` > 0 places frame t at Z = spread·t instead (a motion in place
    stays readable)."""
    for t in range(0, len(J), every):
        dz = spread * t - J[t, 0, 2] if spread > 0 else 0.0
        for chain, colour in zip(hml.KINEMATIC_CHAIN, COLOURS):
            ax.plot(
                J[t, list(chain), 2] + dz,
                J[t, list(chain), 1],
                colour,
                lw=0.7,
                alpha=0.9 if t % dark_every == 0 else 0.3,
            )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speed", type=float, default=1.2, help="m/s of the imposed root (0: unconstrained)")
    ap.add_argument("--hold-feet", type=float, default=0.04, help="m above standing (0: off)")
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--prior", default=None)
    ap.add_argument("--out", default="out/side_views.png")
    a = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    torch.set_num_threads(2)
    body, prior = MannequinBody(), load_prior(a.prior, None, None)
    control = RootControl.line(a.frames, a.speed) if a.speed > 0 else None
    Xs = prior.sample(
        "a person walks forward", a.frames, n=a.samples, seed=a.seed, body=body, control=control, hold_feet=a.hold_feet
    )
    fig, axes = plt.subplots(a.samples, 1, figsize=(14, 2.6 * a.samples), squeeze=False)
    for ax, X in zip(axes[:, 0], Xs):
        J = joint_positions(X, body).numpy()
        g = gait_figures(X, body)
        draw_skeletons(ax, J, every=3, dark_every=15)
        ax.plot(J[:, 10, 2], J[:, 10, 1], "b.", ms=2)
        ax.plot(J[:, 11, 2], J[:, 11, 1], "r.", ms=2)
        ax.axhline(0.0, color="gray", lw=0.5)
        ax.set_aspect("equal")
        ax.set_ylim(-0.05, 1.8)
        ax.set_title(
            f"{a.speed:g} m/s, hold {a.hold_feet:g} m: planted {g['planted']:.2f}, "
            f"{g['steps_per_s']:.2f} steps/s, skating {g['skating_omnicontrol']:.3f}",
            fontsize=9,
        )
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    fig.savefig(a.out, dpi=70)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
