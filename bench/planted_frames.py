"""Which moving frames of a run are not planted (the `planted` metric's complement, frame by frame).

    .venv/bin/python bench/planted_frames.py RUN [RUN ...]
    .venv/bin/python bench/planted_frames.py --plans


For each run folder (``motion.npz``): the moving frames (pelvis > 0.3 m/s), those whose slower
foot moves at >= 0.2 m/s (``mi_msdi.metrics.motion.gait``'s definition) and that foot's speed in
each. Used to read the suite's per-prompt "planted MSDI / prior-only" comparison
(``out/suite/NN-MSDI`` against ``out/suite/NN-prior-only``).

``--plans``: the same count on the footstep plans themselves (:func:`plan_footsteps` on straight
lines of 160 frames at 0.6-3 m/s, ``line_path``), with the swing reaching its landing spot only at
touch-down (``arrive = 1``) and at the default ``FootstepOptions.arrive``, and the planned toes'
OmniControl skating ratio: the final pass pins the feet to the plan, so what the plan does not
plant no run does.
"""

from __future__ import annotations

import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mi_msdi.body.models import MannequinBody  # noqa: E402
from mi_msdi.body.motion import body_inputs, load_motion  # noqa: E402
from mi_msdi.metrics.motion import _speeds  # noqa: E402


def unplanted(run: str, body) -> tuple[int, list[float]]:
    """(moving frames, slower-foot speeds m/s of the moving frames that are not planted)."""
    X = torch.as_tensor(load_motion(os.path.join(run, "motion.npz")).X, dtype=torch.float32)
    with torch.no_grad():
        J = body.joints(*body_inputs(X))[:, :22].numpy()
    _, pel, foot = _speeds(J, 20.0)
    moving = pel > 0.3
    slower = np.minimum(np.maximum(foot[7], foot[10]), np.maximum(foot[8], foot[11]))
    bad = moving & (slower >= 0.2)
    return int(moving.sum()), [round(float(v), 3) for v in slower[bad]]


def plans() -> int:
    from mi_msdi.planning.footsteps import FootstepOptions, plan_footsteps
    from mi_msdi.prior.prior import line_path

    default = FootstepOptions().arrive
    from mi_msdi.metrics.motion import skating_ratio

    print(
        f"| speed m/s | moving frames | not planted, arrive 1 | not planted, arrive {default:g} | "
        f"toe skating (OmniControl), arrive 1 | arrive {default:g} | steps/s |\n|---:|---:|---:|---:|---:|---:|---:|"
    )
    speed = lambda p: np.linalg.norm(np.diff(p[..., [0, 2]], axis=0), axis=-1) * 20.0  # noqa: E731
    for v in (0.6, 0.9, 1.2, 1.5, 2.0, 3.0):
        pelvis, heading = line_path(160, v, height=0.95)
        moving = speed(pelvis) > 0.3
        row, skate = [], []
        for arrive in (1.0, default):
            o = FootstepOptions(arrive=arrive)
            fs = plan_footsteps(pelvis, heading, 20.0, o)
            slower = np.maximum(speed(fs.ankle), speed(fs.toe)).min(1)
            row.append(int((moving & (slower >= 0.2)).sum()))
            J = np.zeros((len(pelvis), 22, 3))
            J[:, 0], J[:, 10], J[:, 11] = pelvis, fs.toe[:, 0], fs.toe[:, 1]
            skate.append(skating_ratio(J, o.toe_height))
        print(
            f"| {v:g} | {int(moving.sum())} | {row[0]} | {row[1]} | {skate[0]:.3f} | {skate[1]:.3f} | "
            f"{fs.steps_per_second(20.0):.2f} |"
        )
    return 0


def main() -> int:
    if sys.argv[1:] == ["--plans"]:
        return plans()
    body = MannequinBody()
    print("| run | moving frames | not planted | slower foot m/s there |\n|---|---:|---:|---|")
    for run in sys.argv[1:]:
        n, speeds = unplanted(run, body)
        print(f"| {run} | {n} | {len(speeds)} | {', '.join(map(str, speeds))} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
