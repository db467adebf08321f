"""Which moving frames of a run are not planted (the `planted` metric's complement, frame by frame).

    .venv/bin/python bench/planted_frames.py RUN [RUN ...]

For each run folder (``motion.npz``): the moving frames (pelvis > 0.3 m/s), those whose slower
foot moves at >= 0.2 m/s (``mi_msdi.metrics.motion.gait``'s definition) and that foot's speed in
each. Used to read the suite's per-prompt "planted MSDI / prior-only" comparison
(``out/suite/NN-MSDI`` against ``out/suite/NN-prior-only``).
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


def main() -> int:
    body = MannequinBody()
    print("| run | moving frames | not planted | slower foot m/s there |\n|---|---:|---:|---|")
    for run in sys.argv[1:]:
        n, speeds = unplanted(run, body)
        print(f"| {run} | {n} | {len(speeds)} | {', '.join(map(str, speeds))} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
