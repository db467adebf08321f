"""Arm carriage: elbow flexion and wrist height, of motion files and of the corpus by source.

    .venv/bin/python bench/arms.py [MOTION.npz ...] [--corpus data/corpus.npz]

Elbow flexion = the angle between upper arm and forearm (0 = straight arm), wrist height = the
wrists above the pelvis joint (m), medians over frames and both arms. A walk with the arms
hanging scores ~20–30 degrees and a wrist a little below the pelvis; arms carried bent in front of
the chest, 80–110 degrees and the wrists 0.1–0.4 m above it. Prints a markdown table.
"""

from __future__ import annotations

import argparse
import collections
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mi_msdi.body.models import MannequinBody  # noqa: E402
from mi_msdi.body.motion import body_inputs, load_motion  # noqa: E402
from mi_msdi.corpus.build import elbow_flexion  # noqa: E402


def carriage(X, body) -> tuple[float, float]:
    """(median elbow flexion in degrees, median wrist height above the pelvis in m) of X (N,135)."""
    with torch.no_grad():
        J = body.joints(*body_inputs(torch.as_tensor(np.asarray(X), dtype=torch.float32)))[:, :22].numpy()
    return float(np.median(elbow_flexion(J))), float(np.median(J[:, [20, 21], 1] - J[:, [0], 1]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("motions", nargs="*", help="motion npz files (generate's motion.npz / coarse.npz, sample's output)")
    ap.add_argument(
        "--corpus", default=None, help="also the corpus by source (and its 'a person walks forward' segments)"
    )
    a = ap.parse_args()
    body = MannequinBody()
    print("| what | segments | elbow flexion deg | wrist above pelvis m |\n|---|---:|---:|---:|")
    for p in a.motions:
        e, w = carriage(load_motion(p).X, body)
        print(f"| {p} | 1 | {e:.0f} | {w:+.2f} |")
    if a.corpus:
        z = np.load(a.corpus, allow_pickle=True)
        rows = collections.defaultdict(list)
        for x, n, t, name in zip(z["X"], z["lengths"], z["texts"], z["names"]):
            src = str(name).split("/")[0]
            e, w = carriage(x[:n], body)
            rows[f"corpus: {src}"].append((e, w))
            if str(t).split("|")[0] == "a person walks forward":
                rows[f"corpus: {src}, 'a person walks forward'"].append((e, w))
        for k, v in sorted(rows.items()):
            v = np.asarray(v)
            print(f"| {k} | {len(v)} | {np.median(v[:, 0]):.0f} | {np.median(v[:, 1]):+.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
