"""Footsteps for the motion stages: the body's foot geometry for the footstep planner, the plan's
footsteps on the surfaces it stands on, a coarse sample's own feet, and footsteps as known
feature channels of the feet for the prior.
"""

from __future__ import annotations

import numpy as np
import torch

from ..body.models import BodyModel
from ..body.motion import FPS, joint_positions
from ..optimise.footlock import ankle_lift
from ..planning.footsteps import Footsteps, FootstepOptions, observed_footsteps, plan_footsteps
from ..planning.refine import Trajectory
from ..planning.plan import SUPPORT_CONTACTS
from ..prior.prior import JointControl


def footstep_options(body: BodyModel) -> FootstepOptions:
    """Foot and leg geometry of ``body``'s rest pose for footstep planning: half the ankles'
    spacing, the ankle above the sole, the ankle-to-toe length, the toe joint above the sole, the
    leg's length (99.5 % of thigh + shin) and where the hips are below the pelvis."""
    r, v = body.rest_joints(), body.rest_vertices()
    sole = float(v[:, 1].min())
    lift = ankle_lift(body)
    foot = v[(v[:, 1] < sole + 0.08) & (v[:, 0] * float(r[7, 0] - r[8, 0]) > 0), 2] - r[7, 2]  # the left sole, along Z
    leg = min(float((r[k] - r[h]).norm() + (r[a] - r[k]).norm()) for h, k, a in ((1, 4, 7), (2, 5, 8)))
    return FootstepOptions(
        lateral=float(abs(r[7, 0] - r[8, 0])) / 2,
        ankle_height=(lift[7] + lift[8]) / 2,
        foot_length=float((r[10] - r[7])[[0, 2]].norm()),
        toe_height=float((r[10, 1] + r[11, 1]) / 2) - sole,
        sole=(float(-foot.min()), float(foot.max())),
        leg=0.995 * leg,
        hip_lateral=float(abs(r[1, 0] - r[2, 0])) / 2,
        hip_drop=float(r[0, 1] - (r[1, 1] + r[2, 1]) / 2),
    )


def plan_feet(traj: Trajectory, body: BodyModel, objects) -> Footsteps:
    """The footstep plan of a trajectory (:func:`mi_msdi.planning.footsteps.plan_footsteps`) on
    the surfaces the plan stands on (:func:`plan_ground`). A jump leaves the feet free from its
    take-off; a sit keeps them where they stand after its turn while the pelvis goes back and
    down onto the seat."""
    ground = plan_ground(traj, objects)
    known = np.asarray(traj.height_known, bool)
    opts, surface = footstep_options(body), (lambda xz: ground(torch.as_tensor(xz)).numpy())
    if traj.plan.gait == "sit" and known.any():
        k = int(np.argmax(known))
        return plan_footsteps(traj.pelvis[:k], traj.heading[:k], traj.fps, opts, ground=surface).held_to(traj.frames)
    free_from = int(np.argmax(known)) + 4 if traj.plan.gait == "jump" and known.any() else None  # after the dip
    return plan_footsteps(traj.pelvis, traj.heading, traj.fps, opts, ground=surface, free_from=free_from)


def own_feet(X0: torch.Tensor, body: BodyModel, hold_feet: float, ground=None) -> Footsteps | None:
    """Without a footstep plan, the coarse sample X0 (N,135)'s own feet (its stances held while
    sampling below ``hold_feet`` m) as the plan MSDI and the foot lock keep
    (:func:`observed_footsteps`), so that MSDS does not pull the legs back toward the prior's
    slower gait and slide them. A foot over a support that ``ground`` ((M,2) xz -> (M,) heights,
    :func:`plan_ground`) raises above the floor is left free (the prior's own feet stay on the floor
    there). None when the sample was not held (``hold_feet`` 0)."""
    if hold_feet <= 0:
        return None
    with torch.no_grad():
        J = joint_positions(X0, body)[:, :22]
    fs = observed_footsteps(J[:, [7, 8]].numpy(), J[:, [10, 11]].numpy(), FPS)
    if ground is not None:
        toe = J[:, [10, 11]][..., [0, 2]].reshape(-1, 2)
        raised = (ground(toe) > 0.01).reshape(-1, 2).numpy()
        fs.weight[raised] = 0.0
    return fs


def feet_control(feet: Footsteps, pelvis: np.ndarray, heading: np.ndarray) -> JointControl:
    """A footstep plan as known feature channels of the feet (ankles 7, 8 and toes 10, 11),
    relative to the root path pelvis (N,3), ``heading`` (N,) it was planned on."""
    w = np.concatenate([feet.weight, feet.weight], 1)
    return JointControl.from_world(np.concatenate([feet.ankle, feet.toe], 1), (7, 8, 10, 11), w, pelvis, heading)


def plan_ground(traj: Trajectory, objects):
    """The surface feet stand on: the floor (y = 0), and the support surface of each object the
    plan puts the feet on top of (or starts them on), over its footprint. ``(M,2) xz -> (M,)`` heights."""
    names = {c.object for c in traj.plan.contacts if c.kind in SUPPORT_CONTACTS}
    tops = [
        (torch.as_tensor(o.aabb[0][[0, 2]]), torch.as_tensor(o.aabb[1][[0, 2]]), o.support_height())
        for o in objects
        if o.name in names
    ]

    def ground(xz: torch.Tensor) -> torch.Tensor:
        h = torch.zeros(len(xz), dtype=xz.dtype)
        for lo, hi, top in tops:
            inside = ((xz >= lo.to(xz.dtype)) & (xz <= hi.to(xz.dtype))).all(-1)
            h = torch.where(inside, torch.clamp_min(h, top), h)
        return h

    return ground
