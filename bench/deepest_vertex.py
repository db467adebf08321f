"""Where a run's body goes deepest into its objects and the floor: the frame, the body part and
the depth; and how low its pelvis goes (a crouch or lunge the contact metrics do not see).

    .venv/bin/python bench/deepest_vertex.py RUN [RUN ...]

For each run folder (``motion.npz`` and ``config.yaml``, the objects rebuilt from it as
``mi-msdi generate`` builds them): over *all* body vertices and every frame, the deepest vertex
inside an object (``mi_msdi.metrics.evaluate.object_depth``, as the suite's ``body_penetration``), its frame, skin part
(the joint that skins it most, ``body.skin_parts()``) and position; the deepest vertex under the
floor (y = 0), its frame and part; the lowest pelvis joint, its frame, and the rest pose's
standing pelvis height. Used to read the suite's ``object_penetration_max``.
"""

from __future__ import annotations

import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mi_msdi.body.models import BODY_JOINT_NAMES, MannequinBody  # noqa: E402
from mi_msdi.body.motion import body_inputs, joint_positions, load_motion  # noqa: E402
from mi_msdi.config import load_yaml  # noqa: E402
from mi_msdi.metrics.evaluate import object_depth  # noqa: E402
from mi_msdi.pipeline.generate import GenerateOptions, scene_objects  # noqa: E402


def deepest(run: str, body) -> tuple[float, int, int, np.ndarray] | None:
    """(depth m, frame, vertex, position) of the deepest vertex inside an object, None if none is."""
    opts = load_yaml(GenerateOptions, os.path.join(run, "config.yaml"))
    X = torch.as_tensor(load_motion(os.path.join(run, "motion.npz")).X, dtype=torch.float32)
    with torch.no_grad():
        V = body.posed_points(*body_inputs(X), torch.arange(len(body.rest_vertices()))).numpy()  # (N,V,3)
    best = None
    for obj in scene_objects(opts):
        lo, hi = obj.aabb
        for f in range(len(V)):
            near = np.nonzero(np.all((V[f] > lo - 0.01) & (V[f] < hi + 0.01), axis=-1))[0]
            depth = object_depth(obj, V[f, near])
            if len(near) and depth.max() > 0 and (best is None or depth.max() > best[0]):
                j = int(near[np.argmax(depth)])
                best = (float(depth.max()), f, j, V[f, j])
    return best


def floor_and_pelvis(run: str, body) -> tuple[float, int, int, float, int]:
    """(depth m under y = 0 (0 if none), its frame, its vertex, the lowest pelvis height m, its frame)."""
    X = torch.as_tensor(load_motion(os.path.join(run, "motion.npz")).X, dtype=torch.float32)
    with torch.no_grad():
        V = body.posed_points(*body_inputs(X), torch.arange(len(body.rest_vertices()))).numpy()
        pelvis = joint_positions(X, body)[:, 0, 1].numpy()
    f, j = np.unravel_index(int(np.argmin(V[..., 1])), V.shape[:2])
    return max(0.0, -float(V[f, j, 1])), int(f), int(j), float(pelvis.min()), int(np.argmin(pelvis))


def main() -> int:
    body = MannequinBody()
    parts = body.skin_parts()
    part = lambda j: BODY_JOINT_NAMES[int(parts[j])] if int(parts[j]) < len(BODY_JOINT_NAMES) else str(int(parts[j]))  # noqa: E731
    standing = float(body.rest_joints()[0, 1]) + body.floor_offset()
    print(f"Standing pelvis height (rest pose): {standing:.3f} m\n")
    print(
        "| run | deepest m | frame | of | skin part | vertex position | under floor m | frame | part | lowest pelvis m | frame |\n"
        "|---|---:|---:|---:|---:|---|---:|---:|---|---:|---:|"
    )
    for run in sys.argv[1:]:
        n = len(load_motion(os.path.join(run, "motion.npz")).X)
        fd, ff, fj, py, pf = floor_and_pelvis(run, body)
        rest = f"{fd:.4f} | {ff if fd > 0 else '-'} | {part(fj) if fd > 0 else '-'} | {py:.3f} | {pf} |"
        hit = deepest(run, body)
        if hit is None:
            print(f"| {run} | 0 | - | {n} | - | - | {rest}")
            continue
        depth, f, j, p = hit
        print(f"| {run} | {depth:.4f} | {f} | {n} | {part(j)} | {[round(float(x), 3) for x in p]} | {rest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
