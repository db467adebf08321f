"""The motion representation X and motion files.

X has shape (N, 3 + 6 + 21*6) per ``docs/conventions.md``: root translation (SMPL-X ``transl``,
metres, Y up), global orientation in 6D, then the 21 SMPL-X body joints in 6D.

Motion files are ``.npz`` with AMASS's keys, so AMASS tools read ours and we read theirs:

- written: ``trans``, ``root_orient``, ``pose_body`` (axis-angle), ``poses`` (N,165: root, body,
  then jaw, eyes and hands at zero, as AMASS's SMPL-X files), ``betas``, ``gender``,
  ``mocap_frame_rate`` and ``mocap_framerate`` (the SMPL-X and the SMPL+H spelling),
  ``surface_model_type = "smplx"``, ``up_axis = "y"``, and ``X`` (exact 6D);
- read: those, or AMASS SMPL-X (``poses`` (N,165) and/or ``root_orient``/``pose_body``) and
  SMPL+H (``poses`` (N,156)) files; hands, jaw and eyes are dropped (X holds the body).
  The up axis is the file's ``up_axis``; without one, a file in AMASS's layout
  (``surface_model_type``, ``mocap_framerate``, ``mocap_time_length`` or ``poses``) is Z-up as
  AMASS is; otherwise it is read off the data (where the body's up points, from the root
  orientation), and a file where that is unclear is refused with what to add. Z-up motions are
  turned to Y-up about the body's rest pelvis, so ``load_motion`` needs the ``body`` for them.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass, field

import numpy as np
import torch

from ..io import atomic_write_bytes
from .rotations import axis_angle_to_6d, matrix_to_6d, rotation_6d_to_axis_angle, rotation_6d_to_matrix
from ..errors import UserError

FPS = 20
NUM_JOINTS = 21
DIM = 3 + 6 + NUM_JOINTS * 6  # 135
MAX_TRANSLATION = 1000.0  # metres; farther roots are a unit or data error


class MotionError(UserError):
    """A motion array or file is malformed."""


def check_X(X: torch.Tensor, where: str = "X") -> None:
    if X.dim() != 2 or X.shape[1] != DIM:
        raise MotionError(
            f"{where}: motion must have shape (N, {DIM}) = root 3 + orient 6 + 21x6, got {tuple(X.shape)}"
        )
    if X.shape[0] < 1:
        raise MotionError(f"{where}: motion has no frames")
    if not torch.isfinite(X).all():
        bad = int(torch.nonzero(~torch.isfinite(X).all(1))[0])
        raise MotionError(f"{where}: motion holds NaN/inf (first at frame {bad})")
    with torch.no_grad():
        far = X[:, :3].abs().amax(1) > MAX_TRANSLATION
        if far.any():
            raise MotionError(
                f"{where}: root translation {X[int(torch.nonzero(far)[0]), :3].tolist()} at frame "
                f"{int(torch.nonzero(far)[0])} is beyond {MAX_TRANSLATION:g} m; expected metres"
            )
        six = X[:, 3:].reshape(len(X), -1, 2, 3).double()
        a, b = six[..., 0, :], six[..., 1, :]
        na, nb = a.norm(dim=-1), b.norm(dim=-1)
        degenerate = (na < 1e-6) | (nb < 1e-6) | (torch.linalg.cross(a, b).norm(dim=-1) < 1e-6 * na * nb)
        if degenerate.any():
            f, j = (int(v) for v in torch.nonzero(degenerate)[0])
            name = "global orientation" if j == 0 else f"body joint {j}"
            raise MotionError(
                f"{where}: the 6D rotation of the {name} at frame {f} is degenerate (zero or "
                "parallel rows): not a rotation"
            )


def split_X(X: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(N,135) -> transl (N,3), global orient 6D (N,6), body pose 6D (N,21,6)."""
    return X[:, :3], X[:, 3:9], X[:, 9:].reshape(-1, NUM_JOINTS, 6)


def join_X(transl: torch.Tensor, orient6: torch.Tensor, pose6: torch.Tensor) -> torch.Tensor:
    return torch.cat([transl, orient6, pose6.reshape(pose6.shape[0], -1)], 1)


def X_from_axis_angle(trans, root_orient, pose_body) -> torch.Tensor:
    """trans (N,3), root_orient (N,3), pose_body (N,63)|(N,21,3) axis-angle -> X (N,135)."""
    trans, ro, pb = (torch.as_tensor(np.asarray(a), dtype=torch.float32) for a in (trans, root_orient, pose_body))
    return join_X(trans, axis_angle_to_6d(ro), axis_angle_to_6d(pb.reshape(-1, NUM_JOINTS, 3)))


def X_to_axis_angle(X: torch.Tensor) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t, o, p = split_X(X.detach())
    return (
        t.numpy(),
        rotation_6d_to_axis_angle(o).numpy(),
        rotation_6d_to_axis_angle(p).reshape(-1, NUM_JOINTS * 3).numpy(),
    )


def body_inputs(X: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """X (N,135) -> (transl (N,3), global_orient (N,3,3), body_pose (N,21,3,3)) for a BodyModel."""
    t, o, p = split_X(X)
    return t, rotation_6d_to_matrix(o), rotation_6d_to_matrix(p)


def canonical_6d(X: torch.Tensor) -> torch.Tensor:
    """Project every 6D block of X onto a valid rotation (Gram-Schmidt then back to 6D)."""
    t, o, p = split_X(X)
    return join_X(t, matrix_to_6d(rotation_6d_to_matrix(o)), matrix_to_6d(rotation_6d_to_matrix(p)))


def joint_positions(X: torch.Tensor, body) -> torch.Tensor:
    """Forward kinematics: the 22 SMPL-X body joints (N,22,3) of motion X on ``body``."""
    return body.joints(*body_inputs(X))[:, :22]


@dataclass
class Motion:
    """A motion X at ``fps`` with the body shape and metadata it belongs to."""

    X: torch.Tensor  # (N,135)
    fps: float = FPS
    betas: np.ndarray = field(default_factory=lambda: np.zeros(10, np.float32))
    gender: str = "neutral"

    def __post_init__(self):
        check_X(self.X, "Motion.X")

    def __len__(self) -> int:
        return self.X.shape[0]

    @classmethod
    def rest(cls, frames: int = 1, transl=(0.0, 0.0, 0.0)) -> "Motion":
        X = torch.zeros(frames, DIM)
        X[:, :3] = torch.tensor(transl, dtype=torch.float32)
        eye6 = torch.tensor([1.0, 0, 0, 0, 1, 0])
        X[:, 3:] = eye6.repeat(1 + NUM_JOINTS)
        return cls(X)


def save_motion(motion: Motion, path: str | os.PathLike) -> None:
    """Write an AMASS-style npz (Y up; see the module docstring), atomically."""
    trans, ro, pb = X_to_axis_angle(motion.X)
    n = len(trans)
    poses = np.concatenate([ro, pb, np.zeros((n, 165 - 66))], 1)  # + jaw, eyes, hands at zero
    buf = io.BytesIO()
    np.savez(
        buf,
        trans=trans.astype(np.float32),
        root_orient=ro.astype(np.float32),
        pose_body=pb.astype(np.float32),
        poses=poses.astype(np.float32),
        betas=np.asarray(motion.betas, np.float32),
        gender=np.str_(motion.gender),
        mocap_frame_rate=np.float32(motion.fps),
        mocap_framerate=np.float32(motion.fps),
        surface_model_type=np.str_("smplx"),
        up_axis=np.str_("y"),
        X=motion.X.detach().numpy().astype(np.float32),
    )
    atomic_write_bytes(os.fspath(path), buf.getvalue())


POSES_LAYOUTS = {165: "SMPL-X", 156: "SMPL+H", 72: "SMPL"}  # root (3) and 21 body joints (63) come first
AMASS_MARKS = ("surface_model_type", "mocap_framerate", "mocap_time_length")


def _pose_arrays(data: dict, path: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """trans (N,3), root_orient (N,3), pose_body (N,63) from our keys or AMASS's ``poses``."""
    if "trans" not in data or not ({"root_orient", "pose_body"} <= set(data) or "poses" in data):
        raise MotionError(
            f"{path}: missing keys; expected trans (N,3) with root_orient (N,3) and pose_body "
            f"(N,63), or AMASS's poses (N,165 SMPL-X / N,156 SMPL+H)"
        )
    trans = data["trans"]
    n = trans.shape[0] if trans.ndim == 2 else -1
    if {"root_orient", "pose_body"} <= set(data):
        ro, pb = data["root_orient"], data["pose_body"]
    else:
        poses = data["poses"]
        if poses.ndim != 2 or poses.shape[1] not in POSES_LAYOUTS:
            raise MotionError(
                f"{path}: poses has shape {poses.shape}, expected (N,165) (SMPL-X), (N,156) (SMPL+H) or (N,72) (SMPL)"
            )
        ro, pb = poses[:, :3], poses[:, 3:66]
    for k, a, shape in (("trans", trans, (n, 3)), ("root_orient", ro, (n, 3)), ("pose_body", pb, (n, 63))):
        if a.shape != shape or n < 1:
            raise MotionError(
                f"{path}: {k} has shape {a.shape}, expected {shape} with N >= 1 "
                f"(pose_body must hold the 21 body joints as axis-angle, 63 values)"
            )
        if a.dtype.kind not in "iuf" or not np.all(np.isfinite(a)):
            bad = int(np.flatnonzero(~np.isfinite(a.astype(np.float64)).all(1))[0]) if a.dtype.kind in "iuf" else 0
            raise MotionError(f"{path}: {k} holds NaN/inf (first at frame {bad})")
    return trans.astype(np.float64), ro.astype(np.float64), pb.astype(np.float64)


def _up_axis(data: dict, root_orient: np.ndarray, path: str) -> str:
    """'y' or 'z': the file's ``up_axis``, AMASS's convention, or the body's up read off the data."""
    if "up_axis" in data:
        up = str(data["up_axis"]).lower()
        if up not in ("y", "z"):
            raise MotionError(f"{path}: up_axis is {up!r}; expected 'y' or 'z'")
        return up
    if any(k in data for k in AMASS_MARKS) or "poses" in data:
        return "z"  # AMASS's layout, and AMASS is Z-up
    from scipy.spatial.transform import Rotation

    body_up = np.median(Rotation.from_rotvec(root_orient).apply([0.0, 1.0, 0.0]), axis=0)
    if body_up[1] > 0.8:
        return "y"
    if body_up[2] > 0.8:
        return "z"
    raise MotionError(
        f"{path}: cannot tell the up axis (no up_axis key, not in AMASS's layout, and the body's up "
        f"is {np.round(body_up, 2).tolist()}); add up_axis='y' or up_axis='z' to the file"
    )


def load_motion(path: str | os.PathLike, fps: float | None = FPS, body=None) -> Motion:
    """Read a motion npz: ours or AMASS's (see the module docstring), or a HumanML3D
    ``new_joint_vecs`` ``.npy`` (put on ``body`` by swing IK). ``fps`` (default 20) must match the
    file's frame rate; pass ``fps=None`` to accept any rate (then use :func:`resample`).
    ``body``: the body model the motion belongs to, needed to turn a Z-up file to Y-up and to put
    HumanML3D joints on a body."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise MotionError(f"{path}: motion file not found")
    if path.endswith(".npy"):  # a HumanML3D clip (new_joint_vecs, 20 fps)
        return _load_humanml3d(path, fps, body)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception as e:  # noqa: BLE001
        raise MotionError(f"{path}: not a readable .npz motion file ({e})") from None
    trans, ro, pb = _pose_arrays(data, path)
    n = len(trans)
    raw_rate = np.asarray(data.get("mocap_frame_rate", data.get("mocap_framerate", FPS)))
    if (
        raw_rate.size != 1
        or raw_rate.dtype.kind not in "iuf"
        or not np.isfinite(raw_rate).all()
        or raw_rate.item() <= 0
    ):
        raise MotionError(
            f"{path}: mocap_frame_rate must be one positive number (frames per second), got {raw_rate.tolist()!r}"
        )
    rate = float(raw_rate.item())
    if fps is not None and abs(rate - fps) > 1e-3:
        raise MotionError(
            f"{path}: frame rate {rate:g} fps, expected {fps:g}; resample it with "
            f"mi_msdi.body.motion.resample(load_motion(path, fps=None), {fps:g})"
        )
    betas = np.asarray(data.get("betas", np.zeros(10)))
    if betas.dtype.kind not in "iuf" or betas.ndim > 1 or not np.all(np.isfinite(betas)) or np.any(np.abs(betas) > 10):
        raise MotionError(
            f"{path}: betas must be one finite shape vector (B,) with |beta| <= 10, got shape "
            f"{betas.shape}"
            + ("" if betas.dtype.kind not in "iuf" or np.all(np.isfinite(betas)) else " holding NaN/inf")
        )
    betas = betas.astype(np.float32).reshape(-1)
    if _up_axis(data, ro, path) == "z":
        if body is None:
            raise MotionError(
                f"{path}: the motion is Z-up (AMASS); load it with the body it belongs to, "
                f"load_motion(path, body=load_body(SMPLX_FILE)), to turn it to Y-up"
            )
        nb = getattr(body, "num_betas", 0)
        rest = body.rest_joints(betas[:nb] if nb else None)[0].detach().double().numpy()
        trans, ro = z_up_to_y_up(trans, ro, rest)
        X = X_from_axis_angle(trans, ro, pb)
    elif "X" in data and data["X"].shape == (n, DIM) and np.all(np.isfinite(data["X"])):
        X = torch.from_numpy(data["X"].astype(np.float32))  # exact 6D (axis-angle is lossy at pi)
    else:
        X = X_from_axis_angle(trans, ro, pb)
    check_X(X, f"{path}")
    return Motion(X, fps=rate, betas=betas, gender=str(data.get("gender", "neutral")))


def _load_humanml3d(path: str, fps: float | None, body) -> Motion:
    """A HumanML3D ``new_joint_vecs`` file (N,263 at 20 fps) as a motion on ``body``."""
    from .features import FeatureError
    from .humanml3d import humanml3d_to_motion, read_new_joint_vecs

    if body is None:
        raise MotionError(
            f"{path}: a HumanML3D new_joint_vecs file holds joints, not a body; load it with the body "
            f"to put them on: load_motion(path, body=load_body('mannequin'))"
        )
    if fps is not None and abs(fps - FPS) > 1e-3:
        raise MotionError(f"{path}: HumanML3D clips are {FPS} fps, expected {fps:g}")
    try:
        X = humanml3d_to_motion(read_new_joint_vecs(path), body).float()
    except FeatureError as e:
        raise MotionError(str(e)) from None
    check_X(X, path)
    return Motion(X, fps=float(FPS))


def interpolate(X: torch.Tensor, frames: torch.Tensor) -> torch.Tensor:
    """X (N,135) at fractional frame indices ``frames`` (M,) (clamped to [0, N-1]): linear in
    translation and 6D between the neighbouring frames, then re-orthonormalised -> (M,135)."""
    n = len(X)
    src = torch.as_tensor(frames, dtype=X.dtype).clamp(0, n - 1)
    i0 = src.floor().long().clamp(max=n - 1)
    i1 = (i0 + 1).clamp(max=n - 1)
    a = (src - i0)[:, None]
    return canonical_6d(X[i0] * (1 - a) + X[i1] * a)


def resample(motion: Motion, fps: float = FPS) -> Motion:
    """Resample to ``fps``: linear in translation and 6D, then re-orthonormalised."""
    n = len(motion)
    duration = (n - 1) / motion.fps
    m = max(1, int(round(duration * fps)) + 1)
    X = interpolate(motion.X, torch.linspace(0, n - 1, m))
    return Motion(X, fps=fps, betas=motion.betas, gender=motion.gender)


def z_up_to_y_up(
    trans: np.ndarray,
    root_orient: np.ndarray,
    rest_pelvis=(0.0, 0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """Convert AMASS Z-up (trans, root_orient axis-angle) to Y-up: the whole body turns by -90 deg
    about X. ``rest_pelvis`` is the body's rest pelvis joint (``body.rest_joints()[0]``), needed
    because SMPL-X rotates about the pelvis while ``trans`` is added after."""
    from scipy.spatial.transform import Rotation

    rx = Rotation.from_euler("x", -90, degrees=True)
    j0 = np.asarray(rest_pelvis, np.float64)
    return rx.apply(np.asarray(trans) + j0) - j0, (rx * Rotation.from_rotvec(root_orient)).as_rotvec()
