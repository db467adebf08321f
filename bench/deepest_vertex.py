"""Where a run's body goes deepest into its objects: the frame, the body part and the depth.

    .venv/bin/python bench/deepest_vertex.py RUN [RUN ...]

For each run folder (``motion.npz`` and ``config.yaml``, the objects rebuilt from it as
``mi-msdi generate`` builds them): over *all* body vertices and every frame, the deepest vertex
behind an object's surface (the depth test of ``mi_msdi.metrics.evaluate.body_penetration``,
which the suite runs on a 3,000-vertex subset every second frame), its frame, skin part
(the joint that skins it most, ``body.skin_parts()``) and position. Used to read the suite's ``object_penetration_max``.
"""

from __future__ import annotations

import os
import sys

import numpy as np
import torch
from scipy.spatial import cKDTree

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mi_msdi.body.models import BODY_JOINT_NAMES, MannequinBody  # noqa: E402
from mi_msdi.body.motion import body_inputs, load_motion  # noqa: E402
from mi_msdi.config import load_yaml  # noqa: E402
from mi_msdi.pipeline.generate import GenerateOptions, scene_objects  # noqa: E402


def deepest(run: str, body) -> tuple[float, int, int, np.ndarray] | None:
    """(depth m, frame, vertex, position) of the deepest vertex inside an object, None if none is."""
    opts = load_yaml(GenerateOptions, os.path.join(run, "config.yaml"))
    X = torch.as_tensor(load_motion(os.path.join(run, "motion.npz")).X, dtype=torch.float32)
    with torch.no_grad():
        V = body.posed_points(*body_inputs(X), torch.arange(len(body.rest_vertices()))).numpy()  # (N,V,3)
    best = None
    for obj in scene_objects(opts):
        pts, nrm = obj.surface_points(20000)
        tree = cKDTree(pts)
        for f in range(len(V)):
            dist, k = tree.query(V[f])
            depth = -((V[f] - pts[k]) * nrm[k]).sum(-1)
            depth[(depth <= 0) | (dist >= 0.15)] = -1.0  # outside, or too far for the sign test
            j = int(np.argmax(depth))
            if depth[j] > 0 and (best is None or depth[j] > best[0]):
                best = (float(depth[j]), f, j, V[f, j])
    return best


def main() -> int:
    body = MannequinBody()
    parts = body.skin_parts()
    print("| run | deepest m | frame | of | skin part | vertex position |\n|---|---:|---:|---:|---:|---|")
    for run in sys.argv[1:]:
        n = len(load_motion(os.path.join(run, "motion.npz")).X)
        hit = deepest(run, body)
        if hit is None:
            print(f"| {run} | 0 | - | {n} | - | - |")
            continue
        depth, f, j, p = hit
        k = int(parts[j])
        name = BODY_JOINT_NAMES[k] if k < len(BODY_JOINT_NAMES) else str(k)
        print(f"| {run} | {depth:.4f} | {f} | {n} | {name} | {[round(float(x), 3) for x in p]} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
