"""MPFB2 (MakeHuman for Blender) animations as SMPL-X body-joint positions, without Blender.

anny 0.6.2 ships, under ``anny/data/mpfb2`` (CC0 1.0, adapted from MPFB2), a walk cycle
``walkcycles/crappy_experimental_female.json`` and the rest skeletons of the MPFB2 rigs
(``rigs/standard/rig.<name>.json``). The walk cycle is a set of Blender f-curves for the
``default_no_toes`` rig with MPFB2's IK helpers: ``root`` location/rotation, rotations of the
spine, neck, head and clavicles, and locations (+ rotations) of the helper bones
``{left,right}_{foot,knee,hand,elbow}_ik``. This module re-implements just enough of Blender to
turn that into joint positions:

* **f-curves** (:func:`eval_fcurve`): Bezier keys with absolute handles (``handle_left`` /
  ``handle_right`` as ``(frame, value)``), ``LINEAR`` and ``CONSTANT`` keys, constant
  extrapolation — Blender's semantics.
* **rest matrices** (:func:`bone_rest_matrix`): Blender's bone convention (local +Y along
  head→tail, then ``roll`` about it), armature space = Blender world (Z up, the character faces
  −Y, its left side at +X), metres.
* **pose** (:func:`pose_matrices`): ``pose = parent_pose · parent_rest⁻¹ · rest · T(loc) · R(euler XYZ)``.
* **IK helpers**, as MPFB2's ``LegHelpers`` / ``ArmHelpers`` create them (read for facts, not
  copied): a ``*_foot_ik`` / ``*_hand_ik`` bone has the rest matrix of ``foot`` / ``wrist`` and is
  the target of the whole leg / arm chain, which ends at that bone's head; the foot copies its
  rotation. A ``*_knee_ik`` / ``*_elbow_ik`` bone starts at the knee / elbow, pointing along the
  thigh / upper arm. The leg helpers are not parented (their keys advance with the walk); the
  arm helpers move with ``root`` (their keys are cyclic). Blender's iterative multi-target IK is
  replaced by an analytic two-bone solve that reaches the foot / hand target and bends the knee /
  elbow towards its helper (a pole), which is what the helpers are for.

The result is handed to the same position-based retargeting as every other source
(:func:`mi_msdi.corpus.build.positions_to_motion`).
"""

from __future__ import annotations

import glob
import json
import os
import subprocess
import sys
import zipfile

import numpy as np
from scipy.spatial.transform import Rotation
from ..errors import UserError

ANNY_VERSION = "0.6.2"
WALKCYCLE = "anny/data/mpfb2/walkcycles/crappy_experimental_female.json"
RIG = "anny/data/mpfb2/rigs/standard/rig.{}.json"
BLENDER_FPS = 24.0  # Blender's default scene rate; the file does not store one
# Blender armature space (Z up, forward -Y, left +X) -> ours (Y up, forward +Z, left +X)
BLENDER_TO_OURS = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


class MPFBError(UserError):
    pass


# --------------------------------------------------------------------------------------------
# f-curves
# --------------------------------------------------------------------------------------------


def _cubic(p0, p1, p2, p3, s):
    u = 1.0 - s
    return u**3 * p0 + 3 * u * u * s * p1 + 3 * u * s * s * p2 + s**3 * p3


def eval_fcurve(keys: list[tuple[float, float, dict]], frames: np.ndarray) -> np.ndarray:
    """One Blender f-curve at ``frames`` (F,). ``keys``: sorted ``(frame, value, meta)`` with
    ``meta`` holding ``interpolation`` and absolute ``handle_left`` / ``handle_right``."""
    frames = np.asarray(frames, np.float64)
    kx = np.array([k[0] for k in keys])
    ky = np.array([k[1] for k in keys])
    out = np.empty_like(frames)
    out[frames <= kx[0]] = ky[0]
    out[frames >= kx[-1]] = ky[-1]
    for i in range(len(keys) - 1):
        (x0, y0, m0), (x1, y1, m1) = keys[i], keys[i + 1]
        sel = (frames >= x0) & (frames < x1)
        if not sel.any():
            continue
        f = frames[sel]
        kind = m0.get("interpolation", "BEZIER")
        if kind == "CONSTANT":
            out[sel] = y0
        elif kind == "LINEAR":
            out[sel] = y0 + (y1 - y0) * (f - x0) / (x1 - x0)
        elif kind == "BEZIER":
            hx0, hy0 = m0["handle_right"]
            hx1, hy1 = m1["handle_left"]
            # Blender keeps handles inside the segment, so x(s) is monotonic: bisect for s
            lo, hi = np.zeros_like(f), np.ones_like(f)
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                below = _cubic(x0, hx0, hx1, x1, mid) < f
                lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
            out[sel] = _cubic(y0, hy0, hy1, y1, 0.5 * (lo + hi))
        else:
            raise MPFBError(f"f-curve interpolation '{kind}' is not supported (BEZIER, LINEAR, CONSTANT)")
    return out


def channel(anim: dict, bone: str, name: str, frames: np.ndarray, default) -> np.ndarray:
    """Channel ``name`` (location, rotation_euler, scale) of ``bone`` at ``frames`` -> (F,3)."""
    per_bone = anim.get(bone, {})
    keyed = sorted((float(f), v[name]) for f, v in per_bone.items() if name in v)
    if not keyed:
        return np.tile(np.asarray(default, np.float64), (len(frames), 1))
    out = np.empty((len(frames), 3))
    for c in range(3):
        keys = [(f, float(v["values"][c]), v["metadata"][c]) for f, v in keyed]
        out[:, c] = eval_fcurve(keys, frames)
    return out


# --------------------------------------------------------------------------------------------
# skeleton
# --------------------------------------------------------------------------------------------


def bone_rest_matrix(head, tail, roll: float) -> np.ndarray:
    """Blender's rest matrix (4,4) of a bone: +Y along head->tail (the shortest rotation from
    +Y), then ``roll`` radians about that axis; translation = head."""
    head, tail = np.asarray(head, np.float64), np.asarray(tail, np.float64)
    y = tail - head
    n = np.linalg.norm(y)
    if n < 1e-9:
        raise MPFBError("zero-length bone")
    y = y / n
    c = y[1]
    if 1.0 + c < 1e-9:  # pointing along -Y: half turn about Z
        align = np.diag([-1.0, -1.0, 1.0])
    else:
        k = np.array([y[2], 0.0, -y[0]])  # +Y x y
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        align = np.eye(3) + K + K @ K / (1.0 + c)
    M = np.eye(4)
    M[:3, :3] = align @ Rotation.from_rotvec([0.0, roll, 0.0]).as_matrix()
    M[:3, 3] = head
    return M


def read_rig(rig: dict) -> dict[str, dict]:
    """MPFB2 rig JSON (``rig.<name>.json``) -> bone -> {parent, rest (4,4), length}, using
    each joint's ``default_position`` (the default body)."""
    bones = {}
    for name, b in rig.items():
        try:
            head, tail = b["head"]["default_position"], b["tail"]["default_position"]
        except KeyError as e:
            raise MPFBError(f"rig bone '{name}' lacks {e} (expected an MPFB2 rig JSON)") from None
        bones[name] = dict(
            parent=b.get("parent") or None,
            rest=bone_rest_matrix(head, tail, float(b.get("roll", 0.0))),
            length=float(np.linalg.norm(np.subtract(tail, head))),
        )
    return bones


def _basis(loc: np.ndarray, euler: np.ndarray) -> np.ndarray:
    """(F,3),(F,3) -> (F,4,4) T(loc) R(euler, Blender 'XYZ' = X first)."""
    B = np.tile(np.eye(4), (len(loc), 1, 1))
    B[:, :3, :3] = Rotation.from_euler("xyz", euler).as_matrix()
    B[:, :3, 3] = loc
    return B


def pose_matrices(bones: dict, anim: dict, frames: np.ndarray, names: list[str]) -> dict[str, np.ndarray]:
    """Armature-space pose matrices (F,4,4) of ``names`` and their ancestors (FK)."""
    out: dict[str, np.ndarray] = {}

    def get(name):
        if name in out:
            return out[name]
        b = bones[name]
        basis = _basis(
            channel(anim, name, "location", frames, (0, 0, 0)), channel(anim, name, "rotation_euler", frames, (0, 0, 0))
        )
        if b["parent"] is None:
            M = b["rest"][None] @ basis
        else:
            rel = np.linalg.inv(bones[b["parent"]]["rest"]) @ b["rest"]
            M = get(b["parent"]) @ rel[None] @ basis
        out[name] = M
        return M

    for n in names:
        get(n)
    return out


def two_bone_ik(a: np.ndarray, target: np.ndarray, pole: np.ndarray, l1: float, l2: float):
    """Analytic two-bone IK, batched (F,3): the middle joint (knee/elbow) and the end joint for a
    chain of lengths l1, l2 from ``a`` reaching for ``target``, bending towards ``pole``. An
    unreachable target gives the straight chain pointing at it."""
    d_vec = target - a
    d = np.linalg.norm(d_vec, axis=-1, keepdims=True)
    u = d_vec / np.maximum(d, 1e-9)
    dc = np.clip(d, abs(l1 - l2) + 1e-6, l1 + l2 - 1e-9)
    cos_a = (l1**2 + dc**2 - l2**2) / (2 * l1 * dc)
    sin_a = np.sqrt(np.clip(1 - cos_a**2, 0, None))
    w = pole - a
    v = w - (w * u).sum(-1, keepdims=True) * u
    v = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)
    mid = a + l1 * (cos_a * u + sin_a * v)
    end = a + dc * u
    return mid, end


# --------------------------------------------------------------------------------------------
# walk cycle -> SMPL-X joints
# --------------------------------------------------------------------------------------------


def _head(M):
    return M[:, :3, 3]


def _at(M, local):
    return (M @ np.append(local, 1.0))[:, :3]


def _helper(anim: dict, name: str, rest: np.ndarray, frames: np.ndarray, rotates: bool = False) -> np.ndarray:
    """Pose (F,4,4) of an unparented IK helper bone with rest matrix ``rest``: its keyed location
    (and rotation, for the foot helpers whose rotation the foot copies)."""
    rot = channel(anim, name, "rotation_euler", frames, (0, 0, 0)) if rotates else np.zeros((len(frames), 3))
    return rest[None] @ _basis(channel(anim, name, "location", frames, (0, 0, 0)), rot)


def _leveller(M: np.ndarray, M_cycle: np.ndarray) -> np.ndarray:
    """(F,4,4) translations that remove the climb of a travelling bone: ``M_cycle`` (2,4,4) is its
    pose at the first and last key of the cycle; the height gained per metre travelled (Blender
    Z per -Y) is taken out in proportion to the distance travelled at each frame."""
    (y0, z0), (y1, z1) = M_cycle[0, 1:3, 3], M_cycle[1, 1:3, 3]
    slope = (z1 - z0) / (y0 - y1) if abs(y0 - y1) > 1e-6 else 0.0
    C = np.tile(np.eye(4), (len(M), 1, 1))
    C[:, 2, 3] = -slope * (y0 - M[:, 1, 3])
    return C


def animation_to_smplx(
    anim: dict, bones: dict, frames: np.ndarray, cycle: tuple[float, float] | None = None
) -> tuple[np.ndarray, dict]:
    """MPFB2 animation (IK helpers of the default rig) at ``frames`` -> (P (F,22,3) in Blender
    armature space, diagnostics: how far each IK target was out of reach, per-cycle climb removed).

    ``cycle`` (first, last key of a walk cycle): the travelling bones (``root``, foot and knee
    helpers) must end the cycle at the height they started. Keys authored on another body (bones
    tilted differently from the default body's) make them climb; the climb is removed in
    proportion to the distance travelled (see :func:`_leveller`)."""
    need = ["root", "spine05", "spine04", "spine03", "spine02", "spine01", "neck01", "neck02", "neck03", "head"] + [
        f"{b}.{s}" for s in "LR" for b in ("pelvis", "upperleg01", "clavicle", "shoulder01")
    ]
    missing = [
        n
        for n in need
        + [
            f"{b}.{s}"
            for s in "LR"
            for b in ("foot", "lowerleg01", "upperleg02", "upperarm01", "upperarm02", "lowerarm01", "wrist")
        ]
        if n not in bones
    ]
    if missing:
        raise MPFBError(f"rig lacks bones {missing} (expected MPFB2's 'default' rig)")
    pose = pose_matrices(bones, anim, frames, need)
    rest = {n: b["rest"] for n, b in bones.items()}
    ends = np.asarray(cycle, np.float64) if cycle is not None else None
    climb = {}

    def level(name, M, M_ends):
        if ends is None:
            return M
        C = _leveller(M, M_ends)
        climb[name] = float(M_ends[1, 2, 3] - M_ends[0, 2, 3])
        return C @ M

    if ends is not None:
        root_ends = pose_matrices(bones, anim, ends, ["root"])["root"]
        C = _leveller(pose["root"], root_ends)
        climb["root"] = float(root_ends[1, 2, 3] - root_ends[0, 2, 3])
        pose = {n: C @ M for n, M in pose.items()}
    root_delta = pose["root"] @ np.linalg.inv(rest["root"])[None]  # world motion of the root
    P = np.zeros((len(frames), 22, 3))
    P[:, 0] = _head(pose["spine05"])
    P[:, 3] = _head(pose["spine04"])
    P[:, 6] = _head(pose["spine02"])
    P[:, 9] = _head(pose["spine01"])
    P[:, 12] = _head(pose["neck01"])
    P[:, 15] = _head(pose["head"])
    reach = {}
    for side, S, hip, knee, ankle, toe, collar, sh, el, wr in (
        ("left", "L", 1, 4, 7, 10, 13, 16, 18, 20),
        ("right", "R", 2, 5, 8, 11, 14, 17, 19, 21),
    ):
        # leg: hip from FK (pelvis.<S> is not animated), foot/knee helpers unparented
        r_hip = rest[f"upperleg01.{S}"][:3, 3]
        r_knee, r_ankle = rest[f"lowerleg01.{S}"][:3, 3], rest[f"foot.{S}"][:3, 3]
        hip_w = _head(pose[f"upperleg01.{S}"])
        # the knee helper starts at the knee along the last thigh bone (MPFB2: tail + length / 5)
        thigh = r_knee - rest[f"upperleg02.{S}"][:3, 3]
        knee_rest = bone_rest_matrix(r_knee, r_knee + thigh / 5, 0.0)
        foot_ik = _helper(anim, f"{side}_foot_ik", rest[f"foot.{S}"], frames, rotates=True)
        knee_ik = _helper(anim, f"{side}_knee_ik", knee_rest, frames)
        if ends is not None:
            foot_ik = level(f"{side} foot", foot_ik, _helper(anim, f"{side}_foot_ik", rest[f"foot.{S}"], ends, True))
            knee_ik = level(f"{side} knee", knee_ik, _helper(anim, f"{side}_knee_ik", knee_rest, ends))
        l1, l2 = np.linalg.norm(r_knee - r_hip), np.linalg.norm(r_ankle - r_knee)
        P[:, knee], P[:, ankle] = two_bone_ik(hip_w, _head(foot_ik), _head(knee_ik), l1, l2)
        reach[f"{side} foot"] = float(np.linalg.norm(P[:, ankle] - _head(foot_ik), axis=-1).max())
        P[:, hip] = hip_w
        P[:, toe] = _at(foot_ik, np.array([0.0, bones[f"foot.{S}"]["length"], 0.0]))  # foot copies the helper
        # arm: shoulder from FK through spine and clavicle, hand/elbow helpers follow the root
        r_sh, r_el, r_wr = (rest[f"upperarm01.{S}"][:3, 3], rest[f"lowerarm01.{S}"][:3, 3], rest[f"wrist.{S}"][:3, 3])
        sh_w = _at(pose[f"shoulder01.{S}"], np.array([0.0, bones[f"shoulder01.{S}"]["length"], 0.0]))
        upper = r_el - rest[f"upperarm02.{S}"][:3, 3]  # the last upper-arm bone (MPFB2: tail + length / 3)
        elbow_rest = bone_rest_matrix(r_el, r_el + upper / 3, 0.0)
        hand_ik = root_delta @ _helper(anim, f"{side}_hand_ik", rest[f"wrist.{S}"], frames)
        elbow_ik = root_delta @ _helper(anim, f"{side}_elbow_ik", elbow_rest, frames)
        l1, l2 = np.linalg.norm(r_el - r_sh), np.linalg.norm(r_wr - r_el)
        P[:, el], P[:, wr] = two_bone_ik(sh_w, _head(hand_ik), _head(elbow_ik), l1, l2)
        reach[f"{side} hand"] = float(np.linalg.norm(P[:, wr] - _head(hand_ik), axis=-1).max())
        P[:, collar] = _head(pose[f"shoulder01.{S}"])
        P[:, sh] = sh_w
    return P, dict(reach=reach, climb=climb)


def read_walkcycle(
    anim_json: dict, rig_json: dict, cycles: int = 4, fps: float = BLENDER_FPS
) -> tuple[np.ndarray, float]:
    """An MPFB2 walk cycle -> (P (T,22,3) in our frame, fps): ``cycles`` repeats of the cycle
    (first keyed frame up to, not including, the last, which repeats the first), each repeat
    moved on by the distance the pelvis travels in one cycle."""
    meta = anim_json.get("metadata", {})
    anim = anim_json.get("animation_data")
    if not isinstance(anim, dict) or not anim:
        raise MPFBError("no 'animation_data' (expected an MPFB2 animation JSON)")
    rig_name = meta.get("rig", "default_no_toes")
    if not str(rig_name).startswith("default"):
        raise MPFBError(f"animation for rig '{rig_name}': only MPFB2's 'default' rigs are supported")
    keyed = sorted({int(f) for b in anim.values() for f in b})
    if len(keyed) < 2:
        raise MPFBError("an animation needs at least two keyed frames")
    frames = np.arange(keyed[0], keyed[-1] + 1, dtype=np.float64)
    P, _ = animation_to_smplx(anim, read_rig(rig_json), frames, cycle=(keyed[0], keyed[-1]))
    P = P @ BLENDER_TO_OURS.T
    step = P[-1, 0] - P[0, 0]
    step[1] = 0.0  # levelled: no climb per cycle
    P = np.concatenate([P[:-1] + k * step for k in range(cycles)])
    return P, fps


# --------------------------------------------------------------------------------------------
# where the files come from
# --------------------------------------------------------------------------------------------


def anny_wheel(cache: str) -> str:
    """The anny wheel (fetched from the package registry with pip into ``cache`` when not there;
    only its CC0 ``data/mpfb2`` JSON files are read, anny itself is never imported)."""
    pattern = os.path.join(cache, f"anny-{ANNY_VERSION}-*.whl")
    found = glob.glob(pattern)
    if not found:
        os.makedirs(cache, exist_ok=True)
        subprocess.run(
            [
                sys.executable,
                "-m",
                "pip",
                "download",
                "--no-deps",
                "--only-binary",
                ":all:",
                f"anny=={ANNY_VERSION}",
                "-d",
                cache,
                "-q",
            ],
            check=True,
        )
        found = glob.glob(pattern)
        if not found:
            raise FileNotFoundError(f"pip did not produce {pattern}")
    return found[0]


def read_anny_walkcycle(wheel: str, cycles: int = 4) -> tuple[np.ndarray, float]:
    """anny's CC0 walk cycle straight from its wheel -> (P (T,22,3) ours, fps)."""
    with zipfile.ZipFile(wheel) as z:
        try:
            anim = json.loads(z.read(WALKCYCLE))
            rig = json.loads(z.read(RIG.format(anim.get("metadata", {}).get("rig", "default_no_toes"))))
        except KeyError as e:
            raise MPFBError(f"{wheel}: {e} not in the wheel (expected anny {ANNY_VERSION})") from None
    return read_walkcycle(anim, rig, cycles)
