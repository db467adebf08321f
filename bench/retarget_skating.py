"""Does the retarget add foot skating? The new captures (CMU shared trials, holosoma climbs)
before and after `positions_to_motion` (position-based retarget to the mannequin, 20 fps, floor).

Contact frames are taken from the source: a foot joint (ankles 7/8, toes 10/11) within 3 cm of
its lowest height over the clip and slower than 0.3 m/s. On exactly those frames (both at
20 fps) the table gives the feet's mean horizontal speed in the source (scaled by the retarget's
leg ratio, so that speeds compare) and on the retargeted body, per category of trial.

    .venv/bin/python bench/retarget_skating.py [--cmu-dir ../shared/data/cmu] [--cache data/cache]
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mi_msdi.body.models import MannequinBody  # noqa: E402
from mi_msdi.body.motion import FPS, joint_positions  # noqa: E402
from mi_msdi.corpus import captures as C  # noqa: E402
from mi_msdi.corpus.build import positions_to_motion  # noqa: E402
from mi_msdi.corpus.retarget import leg_length  # noqa: E402

FEET = [7, 8, 10, 11]


def to_20fps(P: np.ndarray, fps: float) -> np.ndarray:
    t = np.arange(0, (len(P) - 1) / fps + 1e-9, 1 / FPS)
    src = t * fps
    i0 = np.floor(src).astype(int).clip(0, len(P) - 1)
    i1 = (i0 + 1).clip(max=len(P) - 1)
    a = (src - i0)[:, None, None]
    return P[i0] * (1 - a) + P[i1] * a


def contact_speeds(src: np.ndarray, ret: np.ndarray) -> tuple[float, float, int]:
    n = min(len(src), len(ret))
    src, ret = src[:n], ret[:n]
    f = src[:, FEET]
    low = f[..., 1] - f[..., 1].min(0)
    v_src = np.linalg.norm(np.diff(f[..., [0, 2]], axis=0), axis=-1) * FPS
    contact = (low[1:] < 0.03) & (v_src < 0.3)
    v_ret = np.linalg.norm(np.diff(ret[:, FEET][..., [0, 2]], axis=0), axis=-1) * FPS
    k = int(contact.sum())
    return (float(v_src[contact].mean()) if k else 0.0), (float(v_ret[contact].mean()) if k else 0.0), k


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cmu-dir", default=C.CMU_SHARED)
    ap.add_argument("--cache", default="data/cache")
    args = ap.parse_args()
    body = MannequinBody()
    rest = body.rest_joints()[:22].detach().double().numpy()
    rows: dict[str, list] = {}

    def measure(cat, P, fps):
        m = positions_to_motion(P, fps, body)
        with torch.no_grad():
            J = joint_positions(m.X, body).numpy()
        scale = leg_length(rest[None]) / max(leg_length(P), 1e-6)
        rows.setdefault(cat, []).append(contact_speeds(to_20fps(P * scale, fps), J))

    for item in C.cmu_manifest(args.cmu_dir):
        P, fps = C.read_cmu_trial(args.cmu_dir, item)
        measure(f"CMU {item['cat']}", P, fps)
    for _, P, fps in C.read_holosoma_climbs(C.holosoma_wheel(args.cache)):
        measure("holosoma climb", P, fps)
    print("| trials | clips | contact foot-frames | source speed (cm/s) | retargeted speed (cm/s) |")
    print("|---|---:|---:|---:|---:|")
    for cat, rs in rows.items():
        k = sum(r[2] for r in rs)
        s = sum(r[0] * r[2] for r in rs) / max(k, 1)
        t = sum(r[1] * r[2] for r in rs) / max(k, 1)
        print(f"| {cat} | {len(rs)} | {k} | {100 * s:.1f} | {100 * t:.1f} |")


if __name__ == "__main__":
    main()
