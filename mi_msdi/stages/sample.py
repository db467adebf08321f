"""The coarse motion: the prior sampled along the planned trajectory."""

from __future__ import annotations

import torch

from ..body.models import BodyModel
from ..planning.footsteps import Footsteps
from ..planning.refine import Trajectory
from ..prior.prior import HOLD_FEET, MotionPrior, RootControl
from .feet import feet_control

HEIGHT_PULL = 0.5  # soft inpainting weight of the plan's pelvis height where the plan does not prescribe it


def coarse_motion(
    prior: MotionPrior,
    traj: Trajectory,
    body: BodyModel,
    steps: int,
    seed: int,
    feet: Footsteps | None = None,
    hold_feet: float = HOLD_FEET,
) -> torch.Tensor:
    """Sample the prior along the planned trajectory: the plan's per-frame facing and speed (and
    height where it prescribes one) are imposed on the root channels of the features at every
    denoising step, and with ``feet`` the planned footsteps on the feet's channels, so the legs
    are sampled for that speed, turning and stepping; elsewhere the pelvis is pulled softly
    toward the plan's standing height (``HEIGHT_PULL``; some samples otherwise walk 10-15 cm
    crouched). Feet in contact are held still at every step (``hold_feet``,
    :mod:`mi_msdi.prior.contact`). A plan of stages samples each stage with its own prompt, blended
    across the seams (:mod:`mi_msdi.prior.stages`). Plans longer than the prior's trained length are
    sampled in overlapping windows. Placed at the plan's start."""
    control = RootControl.from_path(traj.pelvis, traj.heading, traj.height_known, height_pull=HEIGHT_PULL)
    X = prior.sample(
        traj.plan.motion_prompt,
        frames=traj.frames,
        steps=steps,
        control=control,
        seed=seed,
        body=body,
        heading=RootControl.start_heading(traj.heading),
        origin=(float(traj.pelvis[0, 0]), float(traj.pelvis[0, 2])),
        joints=feet_control(feet, traj.pelvis, traj.heading) if feet is not None else None,
        hold_feet=hold_feet,
        stages=traj.stages or None,
    )
    return X[0]
