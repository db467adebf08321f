"""The hand-written passes over a motion (N,135): legs bent onto a seat, feet stood on a top,
feet tucked over an object jumped over, and the final foot lock. Each returns a new motion and
leaves plans it does not apply to unchanged; :class:`mi_msdi.stages.job.Pass` reports how far
each moves the joints.
"""

from __future__ import annotations

import numpy as np
import torch

from ..body import features as hml
from ..body.models import BodyModel
from ..body.motion import FPS, joint_positions
from ..planning.footsteps import Footsteps
from ..metrics.evaluate import gait_figures
from ..optimise.footlock import follow_footsteps, foot_lock, seated_legs, standing_legs, upright_torso
from ..optimise.msdi import support_heights
from ..planning.refine import Trajectory
from ..planning.plan import SUPPORT_CONTACTS
from .feet import plan_ground


def seat_legs(X: torch.Tensor, body: BodyModel, traj: Trajectory) -> torch.Tensor:
    """For a "sit" plan, bend the legs into a seated pose and stand the torso up as the planned
    pelvis goes down onto the seat (weight 0 standing .. 1 seated,
    :func:`mi_msdi.optimise.footlock.seated_legs`, :func:`~mi_msdi.optimise.footlock.upright_torso`),
    upright by halfway down and after a planned stand-up, facing the plan's heading. X (N,135) ->
    (N,135); other plans, and sits whose pelvis drops less than 5 cm, are returned unchanged. The
    pass exists because the prior's own samples do not fold the legs onto a seat (lowered with
    straight legs the body goes through seat and floor; the model card)."""
    if traj.plan.gait != "sit":
        return X
    y = traj.pelvis[:, 1]
    drop = float(y[0] - y.min())  # down onto the seat (and up again after it, for a stand-up)
    if drop < 0.05:
        return X
    w = torch.as_tensor(np.clip((y[0] - y) / drop, 0.0, 1.0) * traj.height_known, dtype=X.dtype)
    up = (2 * w).clamp_max(1.0)  # upright by halfway down (the sample folded over to its knees there)
    risen = torch.as_tensor((np.arange(len(y)) > int(np.argmin(y))) & traj.height_known)  # a stand-up and after it
    up = torch.where(risen, 1.0, up)  # ... ends upright (the prior's stand-up ended stooped 29 degrees forward)
    k, k_up = w > 0, (w > 0) | risen  # legs only where seated: a straight leg's IK at weight 0 still turns its knee
    Y = X.clone()
    heading = torch.as_tensor(traj.heading, dtype=X.dtype)
    Y[k_up] = upright_torso(X[k_up], up[k_up], heading[k_up])  # facing the plan (a stand-up sample spun 360 degrees)
    Y[k] = seated_legs(Y[k], body, w[k], heading[k])
    return Y


def landing_frame(on_top: np.ndarray) -> int:
    """The first frame of the last run of ``on_top`` frames (the planned pelvis at its final height):
    where the body comes to stand on the top. A jump's arc passes that height on its way up too."""
    off = np.nonzero(~on_top)[0]
    return int(off[-1]) + 1 if len(off) else 0


def stand_on_support(X: torch.Tensor, body: BodyModel, traj: Trajectory, objects) -> torch.Tensor:
    """For a plan that ends with the feet on an object's top, put the feet on that top over the
    frames the planned pelvis is at its final height (ramped in over 4 frames,
    :func:`mi_msdi.optimise.footlock.standing_legs`), and stand the body up over the half second
    after it reaches that height (:func:`mi_msdi.optimise.footlock.upright_torso`). After a jump
    both feet land at once: they reach down over the 3 frames before the landing and are planted
    under where the hips are in the last frame. After a step the feet go under the hips and the
    footstep plan places them. X (N,135) -> (N,135); other plans are returned unchanged. The pass
    exists because the prior's own jumps and steps end bent forward at the waist."""
    name = traj.plan.contact_object("feet_on_top")
    obj = next((o for o in objects if o.name == name), None)
    if obj is None:
        return X
    on_top = np.isclose(traj.pelvis[:, 1], traj.pelvis[-1, 1]) & traj.height_known
    if not on_top[-1]:
        return X
    jump = traj.plan.gait == "jump"
    k0 = landing_frame(on_top)
    w = np.clip((np.arange(len(X)) - k0 + 1 + (3 if jump else 0)) / 4.0, 0.0, 1.0)
    h = torch.full((len(X),), obj.support_height(), dtype=X.dtype)
    place = None
    up = np.clip((np.arange(len(X)) - k0) / (0.5 * FPS), 0.0, 1.0)  # standing up over half a second
    X = upright_torso(X, torch.as_tensor(up, dtype=X.dtype))
    if jump:  # the feet where the hips come to rest
        with torch.no_grad():
            place = joint_positions(X[-1:], body)[0, [1, 2]][:, [0, 2]]  # (2,2) the hips' x, z at the end
    return standing_legs(X, body, torch.as_tensor(w, dtype=X.dtype), h, place=place)


def clear_over(X: torch.Tensor, body: BodyModel, traj: Trajectory, objects, margin: float = 0.25) -> torch.Tensor:
    """For a jump over an object, tuck the feet up to 5 cm above its top while the planned pelvis
    is over its footprint (grown by ``margin`` m), blended in and out over 5 frames
    (:func:`mi_msdi.optimise.footlock.standing_legs`: soles flat at that height under the hips).
    X (N,135) -> (N,135); other plans are returned unchanged. The pass exists because the prior's
    own jumps glide with straight legs (their feet would pass through the object)."""
    name = traj.plan.contact_object("jump_over")
    obj = next((o for o in objects if o.name == name), None)
    if obj is None:
        return X
    lo, hi = obj.aabb
    xz = traj.pelvis[:, [0, 2]]
    over = np.all((xz >= lo[[0, 2]] - margin) & (xz <= hi[[0, 2]] + margin), axis=1).astype(float)
    w = np.convolve(np.pad(over, 2, mode="edge"), np.ones(5) / 5, mode="valid")  # in and out over 5 frames
    if not w.any():
        return X
    h = torch.full((len(X),), float(hi[1]) + 0.05, dtype=X.dtype)
    return standing_legs(X, body, torch.as_tensor(w, dtype=X.dtype), h)


def lock_feet(
    X: torch.Tensor,
    body: BodyModel,
    traj: Trajectory,
    objects,
    contact: torch.Tensor | None,
    feet: Footsteps | None = None,
):
    """The final foot-lock pass. ``contact`` (N,4), the optimiser's estimate of the prior's foot
    contacts, pins the contact feet, and every sole is put on the floor or on the top the plan
    stands on (:func:`plan_ground`); then, with a footstep plan ``feet``, the feet are put on it
    where it holds them (:func:`mi_msdi.optimise.footlock.follow_footsteps`). Where the plan leaves
    a foot free (e.g. the landing of a jump), and without ``contact``, the contacts are
    HumanML3D's rule on X, none where the plan expects none (take-off, flight). Returns the locked
    motion and the gait figures before and after it."""
    if contact is None or feet is not None:  # the optimiser's estimate is the plan's stance there
        with torch.no_grad():
            contact = hml.motion_to_features(X, body)[:, hml.CONTACTS]
        supports = {
            o.name: o.support_height()
            for o in objects
            if any(c.object == o.name and c.kind in SUPPORT_CONTACTS for c in traj.plan.contacts)
        }
        contact = contact * support_heights(traj, supports)[1][:, None]
    ankles = contact[:, [0, 2]] > 0.5  # left ankle 7, right ankle 8
    before = gait_figures(X, body)
    if feet is not None:
        ankles = ankles & (torch.as_tensor(feet.weight) < 1e-6)
    ground = plan_ground(traj, objects)
    Y = foot_lock(X, body, ankles, ground=ground)
    if feet is not None:  # last, so that nothing moves the feet off the plan where it holds them
        Y = follow_footsteps(
            Y,
            body,
            torch.as_tensor(feet.ankle),
            torch.as_tensor(feet.toe),
            torch.as_tensor(feet.weight),
            stance=torch.as_tensor(feet.stance),
        )
        # and where it lets a foot go (a running swing, a jump's flight), no sole into the surface
        free = torch.as_tensor(feet.weight) < 1e-6
        if bool(free.any()):  # a walk the plan holds throughout skips the vertex pass
            Y = foot_lock(Y, body, torch.zeros_like(ankles), ground=ground, only=free)
    return Y, {
        "before": before,
        "after": gait_figures(Y, body),
        "contact_frames": ankles.sum(0).tolist(),
        "planned_steps": 0 if feet is None else len(feet.steps),
    }
