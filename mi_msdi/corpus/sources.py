"""Readers for the motion capture that ships inside packages, as SMPL-X body-joint positions.

Every reader returns ``(P, fps)`` with P (T,22,3): world positions of the 22 SMPL-X body joints
(pelvis + 21, SMPL-X order) in metres, Y up, in the source's own scale. Joints the source lacks
are placed rigidly from its segments (documented per source).

Sources
- DeepMimic clips in ``pybullet_data/data/motions`` (pybullet, zlib licence): JSON
  ``{"Loop", "Frames"}``, 44 values per frame (duration, root position, root quaternion wxyz,
  chest, neck, right hip/knee/ankle/shoulder/elbow, left hip/knee/ankle/shoulder/elbow; knees and
  elbows are single angles about the segment's z axis). Skeleton offsets from DeepMimic's
  ``humanoid3d`` (the URDF in ``pybullet_data/humanoid`` scaled by 0.25). The character faces +X
  with its right side at +Z.
- BVH files (``bvhtools`` sdist ``testBvhFiles``): a LaFAN1-style 22-joint skeleton (test.bvh,
  test2.bvh; centimetres) and a Rigify-style 19-joint one (test3.bvh; metres).
- CMU captures 01_01 and 01_03 in the cgspeed BVH conversion, from Debian's ``assimp-testmodels``
  (``/usr/share/assimp/models/BVH``; BSD-3 package, CMU's "free for use in research and
  commercial projects"): 31 joints, 120 fps, Y up, units of 0.056444 m.
"""

from __future__ import annotations

import json
import os
import re

import numpy as np
from scipy.spatial.transform import Rotation
from ..errors import UserError

# --------------------------------------------------------------------------------------------
# DeepMimic
# --------------------------------------------------------------------------------------------

# humanoid3d offsets (parent frame, metres) and the 44-value frame layout
_DM_OFFSETS = {
    "chest": (0.0, 0.236151, 0.0),
    "neck": (0.0, 0.223894, 0.0),
    "right_hip": (0.0, 0.0, 0.084887),
    "right_knee": (0.0, -0.421546, 0.0),
    "right_ankle": (0.0, -0.40987, 0.0),
    "right_shoulder": (-0.02405, 0.24350, 0.18311),
    "right_elbow": (0.0, -0.274788, 0.0),
    "right_wrist": (0.0, -0.258947, 0.0),
    "left_hip": (0.0, 0.0, -0.084887),
    "left_knee": (0.0, -0.421546, 0.0),
    "left_ankle": (0.0, -0.40987, 0.0),
    "left_shoulder": (-0.02405, 0.24350, -0.18311),
    "left_elbow": (0.0, -0.274788, 0.0),
    "left_wrist": (0.0, -0.258947, 0.0),
}
_DM_LAYOUT = [
    ("chest", 4),
    ("neck", 4),
    ("right_hip", 4),
    ("right_knee", 1),
    ("right_ankle", 4),
    ("right_shoulder", 4),
    ("right_elbow", 1),
    ("left_hip", 4),
    ("left_knee", 1),
    ("left_ankle", 4),
    ("left_shoulder", 4),
    ("left_elbow", 1),
]
_DM_TOE = np.array([0.13, -0.055, 0.0])  # front of the foot box in the ankle frame
_DM_HEAD = np.array([0.0, 0.175, 0.0])  # head centre in the neck frame
# DeepMimic frame (forward +X, right +Z) -> ours (forward +Z, left +X)
_DM_TO_OURS = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])


def _quat_wxyz(q) -> Rotation:
    q = np.asarray(q, np.float64)
    return Rotation.from_quat(np.concatenate([q[..., 1:], q[..., :1]], -1))


def _partial(local: Rotation, t: float) -> Rotation:
    return Rotation.from_rotvec(local.as_rotvec() * t)


def deepmimic_loops(path: str) -> bool:
    """Whether a DeepMimic clip is a cycle (``"Loop": "wrap"``)."""
    with open(path) as f:
        return str(json.load(f).get("Loop", "none")).lower() == "wrap"


def read_deepmimic(path: str) -> tuple[np.ndarray, float]:
    """A DeepMimic clip -> (P (T,22,3) in our frame, fps)."""
    with open(path) as f:
        data = json.load(f)
    frames = np.asarray(data["Frames"], np.float64)
    if frames.ndim != 2 or frames.shape[1] != 44:
        raise UserError(f"{path}: expected 44 values per frame (DeepMimic humanoid3d), got {frames.shape}")
    dur = frames[:, 0]
    fps = 1.0 / float(np.median(dur[dur > 0]))
    root_pos = frames[:, 1:4]
    R = {"root": _quat_wxyz(frames[:, 4:8])}
    local = {}
    i = 8
    for name, n in _DM_LAYOUT:
        v = frames[:, i : i + n]
        local[name] = _quat_wxyz(v) if n == 4 else Rotation.from_rotvec(v[:, :1] * np.array([[0.0, 0.0, 1.0]]))
        i += n
    off = {k: np.asarray(v) for k, v in _DM_OFFSETS.items()}
    pos = {"root": root_pos}
    R["chest"] = R["root"] * local["chest"]
    pos["chest"] = pos["root"] + R["root"].apply(off["chest"])
    R["neck"] = R["chest"] * local["neck"]
    pos["neck"] = pos["chest"] + R["chest"].apply(off["neck"])
    for side in ("right", "left"):
        for a, b, c in (
            (f"{side}_hip", f"{side}_knee", f"{side}_ankle"),
            (f"{side}_shoulder", f"{side}_elbow", f"{side}_wrist"),
        ):
            parent = "root" if a.endswith("hip") else "chest"
            R[a] = R[parent] * local[a]
            pos[a] = pos[parent] + R[parent].apply(off[a])
            R[b] = R[a] * local[b]
            pos[b] = pos[a] + R[a].apply(off[b])
            if c in local:
                R[c] = R[b] * local[c]
            pos[c] = pos[b] + R[b].apply(off[c])
    # spine distributed over three SMPL-X joints, collars rigid with the chest
    r1 = R["root"] * _partial(local["chest"], 1 / 3)
    r2 = R["root"] * _partial(local["chest"], 2 / 3)
    s1 = pos["root"] + R["root"].apply(off["chest"] / 3)
    s2 = s1 + r1.apply(off["chest"] / 3)
    s3 = s2 + r2.apply(off["chest"] / 3)
    P = np.zeros((len(frames), 22, 3))
    P[:, 0] = pos["root"]
    P[:, 3], P[:, 6], P[:, 9] = s1, s2, pos["chest"]
    del s3
    P[:, 12] = pos["neck"]
    P[:, 15] = pos["neck"] + R["neck"].apply(_DM_HEAD)
    for side, hip, knee, ankle, foot, collar, sh, el, wr in (
        ("left", 1, 4, 7, 10, 13, 16, 18, 20),
        ("right", 2, 5, 8, 11, 14, 17, 19, 21),
    ):
        P[:, hip] = pos[f"{side}_hip"]
        P[:, knee] = pos[f"{side}_knee"]
        P[:, ankle] = pos[f"{side}_ankle"]
        P[:, foot] = pos[f"{side}_ankle"] + R[f"{side}_ankle"].apply(_DM_TOE)
        P[:, collar] = pos["chest"] + R["chest"].apply(0.5 * off[f"{side}_shoulder"])
        P[:, sh] = pos[f"{side}_shoulder"]
        P[:, el] = pos[f"{side}_elbow"]
        P[:, wr] = pos[f"{side}_wrist"]
    return P @ _DM_TO_OURS.T, fps


# --------------------------------------------------------------------------------------------
# BVH
# --------------------------------------------------------------------------------------------


def read_bvh(path: str, text: str | None = None) -> tuple[dict[str, np.ndarray], float]:
    """World positions of every BVH joint (and ``<joint>_end`` for End Sites): name -> (T,3).
    ``text``: the file's contents when already read (e.g. from a gzip), ``path`` then names it."""
    if text is None:
        with open(path) as f:
            text = f.read()
    head, _, motion = text.partition("MOTION")
    tokens = head.split()
    names, parents, offsets, channels = [], [], [], []
    stack: list[int] = []
    i = 0
    pending_end = False
    while i < len(tokens):
        tok = tokens[i]
        if tok in ("ROOT", "JOINT"):
            names.append(tokens[i + 1])
            parents.append(stack[-1] if stack else -1)
            channels.append([])
            offsets.append(None)
            i += 2
        elif tok == "End":
            names.append(names[stack[-1]] + "_end")
            parents.append(stack[-1])
            channels.append([])
            offsets.append(None)
            pending_end = True
            i += 2
        elif tok == "{":
            stack.append(len(names) - 1)
            i += 1
        elif tok == "}":
            stack.pop()
            i += 1
        elif tok == "OFFSET":
            offsets[-1] = np.array([float(t) for t in tokens[i + 1 : i + 4]])
            i += 4
        elif tok == "CHANNELS":
            n = int(tokens[i + 1])
            channels[-1] = tokens[i + 2 : i + 2 + n]
            i += 2 + n
        else:
            i += 1
    del pending_end
    m = re.search(r"Frames:\s*(\d+)\s*Frame Time:\s*([0-9.eE+-]+)", motion)
    if not m:
        raise UserError(f"{path}: no 'Frames:' / 'Frame Time:' in the MOTION section")
    nframes, ft = int(m.group(1)), float(m.group(2))
    data = np.array(motion[m.end() :].split(), dtype=np.float64)
    width = sum(len(c) for c in channels)
    if data.size < nframes * width:
        raise UserError(f"{path}: truncated motion data ({data.size} values for {nframes} x {width})")
    data = data[: nframes * width].reshape(nframes, width)
    world_R: list = [None] * len(names)
    world_p: list = [None] * len(names)
    col = 0
    for j, name in enumerate(names):
        ch = channels[j]
        vals = data[:, col : col + len(ch)]
        col += len(ch)
        trans = offsets[j][None].repeat(nframes, 0)
        rot_axes, rot_vals = "", []
        for k, c in enumerate(ch):
            if c.endswith("position"):
                trans = trans.copy()
                trans[:, "XYZ".index(c[0])] = vals[:, k]
            elif c.endswith("rotation"):
                rot_axes += c[0]
                rot_vals.append(vals[:, k])
        local = (
            Rotation.from_euler(rot_axes, np.stack(rot_vals, 1), degrees=True)
            if rot_axes
            else Rotation.identity(nframes)
        )
        p = parents[j]
        if p < 0:
            world_R[j], world_p[j] = local, trans
        else:
            world_R[j] = world_R[p] * local
            world_p[j] = world_p[p] + world_R[p].apply(trans)
    return dict(zip(names, world_p)), 1.0 / ft


# joint of the source for each SMPL-X body joint; a tuple averages several source points
BVH_MAPS = {
    "lafan": {
        0: "Hips",
        1: "LeftUpLeg",
        2: "RightUpLeg",
        3: "Spine",
        4: "LeftLeg",
        5: "RightLeg",
        6: "Spine1",
        7: "LeftFoot",
        8: "RightFoot",
        9: "Spine2",
        10: "LeftToe",
        11: "RightToe",
        12: "Neck",
        13: "LeftShoulder",
        14: "RightShoulder",
        15: "Head",
        16: "LeftArm",
        17: "RightArm",
        18: "LeftForeArm",
        19: "RightForeArm",
        20: "LeftHand",
        21: "RightHand",
    },
    # CMU mocap in the cgspeed BVH conversion (Debian's assimp-testmodels: 01_01.bvh, 01_03.bvh)
    "cmu": {
        0: "Hips",
        1: "LeftUpLeg",
        2: "RightUpLeg",
        3: "Spine",
        4: "LeftLeg",
        5: "RightLeg",
        6: "Spine1",
        7: "LeftFoot",
        8: "RightFoot",
        9: ("Spine1", "Neck1"),
        10: "LeftToeBase",
        11: "RightToeBase",
        12: "Neck1",
        13: ("LeftShoulder", "LeftArm"),
        14: ("RightShoulder", "RightArm"),
        15: "Head",
        16: "LeftArm",
        17: "RightArm",
        18: "LeftForeArm",
        19: "RightForeArm",
        20: "LeftHand",
        21: "RightHand",
    },
    "rigify": {
        0: "pelvis",
        1: "thigh.L",
        2: "thigh.R",
        3: "spine",
        4: "shin.L",
        5: "shin.R",
        6: ("spine", "spine.001"),
        7: "foot.L",
        8: "foot.R",
        9: "spine.001",
        10: "foot.L_end",
        11: "foot.R_end",
        12: "neck",
        13: "shoulder.L",
        14: "shoulder.R",
        15: "face",
        16: "upper_arm.L",
        17: "upper_arm.R",
        18: "forearm.L",
        19: "forearm.R",
        20: "forearm.L_end",
        21: "forearm.R_end",
    },
}


def bvh_to_smplx_positions(positions: dict[str, np.ndarray], kind: str | dict, unit: float) -> np.ndarray:
    """The 22 SMPL-X body joints (T,22,3) from a source's joint positions by name: ``kind`` names a
    map of :data:`BVH_MAPS` or is one (SMPL-X joint -> source joint, or a tuple of them to average)."""
    mapping = BVH_MAPS[kind] if isinstance(kind, str) else kind
    T = len(next(iter(positions.values())))
    P = np.zeros((T, 22, 3))
    for j, src in mapping.items():
        srcs = src if isinstance(src, tuple) else (src,)
        missing = [s for s in srcs if s not in positions]
        if missing:
            raise UserError(f"BVH skeleton '{kind}' lacks joints {missing}")
        P[:, j] = np.mean([positions[s] for s in srcs], 0)
    return P * unit


CMU_UNIT = 0.056444  # metres per cgspeed BVH unit ((1 / 0.45) inch, the CMU ASF length unit)
CMU_BVH_DIR = "/usr/share/assimp/models/BVH"  # Debian package assimp-testmodels
CMU_FILES = ("01_01.bvh", "01_03.bvh")  # jumps and turns; climbing onto a platform, walking, backward steps


def read_bvh_as_smplx(path: str, text: str | None = None) -> tuple[np.ndarray, float]:
    """A BVH file of a known skeleton (CMU/cgspeed, LaFAN1-style or Rigify-style) -> (P (T,22,3)
    metres, fps); ``text`` as :func:`read_bvh`."""
    positions, fps = read_bvh(path, text)
    if "LHipJoint" in positions:
        P = bvh_to_smplx_positions(positions, "cmu", CMU_UNIT)
    elif "LeftUpLeg" in positions:
        P = bvh_to_smplx_positions(positions, "lafan", 0.01)  # centimetres
    elif "thigh.L" in positions:
        P = bvh_to_smplx_positions(positions, "rigify", 1.0)
    else:
        raise UserError(
            f"{path}: unknown BVH skeleton (expected CMU/cgspeed, LaFAN1/Mixamo-style or Rigify joint names)"
        )
    return P, fps


def find_pybullet_motions() -> str | None:
    try:
        import pybullet_data
    except ImportError:
        return None
    d = os.path.join(pybullet_data.getDataPath(), "data", "motions")
    return d if os.path.isdir(d) else None
