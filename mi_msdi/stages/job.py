"""The motion stages of a job and the context they share.

A job (``mi-msdi generate``) is a list of named stages run in order over one :class:`MotionJob`:
each reads the fields it needs, writes the motion ``job.X`` (and what later stages use), and
returns a report (a dict, or None) that :func:`run_stages` files under the stage's name with the
seconds it took. Stages hold configuration only; everything a run produces lives in the job.

==========================  ======================================================================
stage                       what it does
==========================  ======================================================================
:class:`PlanFeet`           footstep plan along the trajectory (``job.feet``; ``job.kept`` = it)
:class:`CoarseSample`       the prior sampled along the plan (``job.X``)
:class:`LoadMotion`         ``job.X`` from a motion file (a resumed run's coarse motion)
:class:`SaveMotion`         ``job.X`` to a motion file
:class:`HoldOwnFeet`        without a footstep plan, the sample's own stances as ``job.kept``
:class:`Optimise`           MSDI (``job.X``, ``job.history``, ``job.contact``)
:class:`SeatLegs`           legs bent onto a seat (a :class:`Pass`: reports how far it moved the joints)
:class:`StandOnSupport`     feet stood on the top the plan ends on (a :class:`Pass`)
:class:`ClearOver`          feet tucked over an object jumped over (a :class:`Pass`)
:class:`FootLock`           the final foot lock (:func:`.passes.lock_feet`)
==========================  ======================================================================
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Protocol

import torch

from ..body.models import BodyModel
from ..body.motion import Motion, load_motion, save_motion
from ..metrics.evaluate import pass_displacement
from ..optimise.msdi import MSDIConfig, MSDIOptimizer, MSDIProblem
from ..planning.footsteps import Footsteps
from ..planning.refine import Trajectory
from ..prior.prior import HOLD_FEET, MotionPrior
from .feet import own_feet, plan_feet, plan_ground
from .passes import clear_over, lock_feet, seat_legs, stand_on_support
from .sample import coarse_motion


@dataclass
class MotionJob:
    """What the motion stages share. ``body``, ``objects``, ``traj`` and ``prior`` are the job's
    inputs; the rest is filled in by the stages: ``X`` (N,135) the motion so far, ``feet`` the
    footstep plan, ``kept`` the feet MSDI and the foot lock hold, ``contact`` (N,4) MSDI's foot
    contact estimate, ``history`` MSDI's per-iteration losses, ``reports`` and ``seconds`` per stage
    name (:func:`run_stages`), ``log`` the job's log line writer."""

    body: BodyModel
    objects: list
    traj: Trajectory
    prior: MotionPrior | None
    log: Callable[[str], None] = print
    X: torch.Tensor | None = None
    feet: Footsteps | None = None
    kept: Footsteps | None = None
    contact: torch.Tensor | None = None
    history: list = field(default_factory=list)
    reports: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)

    def passes(self) -> dict:
        """How far each hand-written pass moved the joints (cm; :func:`pass_displacement`)."""
        return {name: rep["moved_cm"] for name, rep in self.reports.items() if rep and "moved_cm" in rep}


class Stage(Protocol):
    name: str

    def __call__(self, job: MotionJob) -> dict | None: ...


def run_stages(job: MotionJob, stages: list[Stage]) -> MotionJob:
    """Run ``stages`` in order over ``job``, timing each (``job.seconds``) and filing its report
    under its name (``job.reports``). A stage that leaves a non-finite motion stops the job with a
    RuntimeError naming it (a bug, or an optimiser step too large: nothing is written)."""
    for stage in stages:
        if stage.name in job.seconds:
            raise ValueError(f"two stages named {stage.name!r}")
        t0 = time.perf_counter()
        job.reports[stage.name] = stage(job)
        job.seconds[stage.name] = time.perf_counter() - t0
        if job.X is not None and not torch.isfinite(job.X).all():
            raise RuntimeError(
                f"stage {stage.name!r} produced a non-finite motion; nothing written (rerun with "
                "--resume after lowering --lr)"
            )
    return job


@dataclass(frozen=True)
class PlanFeet:
    """The footstep plan of the trajectory on the surfaces it stands on (:func:`.feet.plan_feet`)."""

    name: str = "footsteps"

    def __call__(self, job: MotionJob) -> dict:
        job.feet = job.kept = plan_feet(job.traj, job.body, job.objects)
        rate = job.feet.steps_per_second(job.traj.fps)
        job.log(f"footsteps: {len(job.feet.steps)} steps ({rate:.2f} per second)")
        return {"steps": len(job.feet.steps), "steps_per_second": rate}


@dataclass(frozen=True)
class CoarseSample:
    """The prior sampled along the plan (:func:`.sample.coarse_motion`): ``steps`` DDIM steps from
    ``seed``, stance feet held below ``hold_feet`` m (0: off), with the plan's footsteps if any."""

    steps: int
    seed: int
    hold_feet: float = HOLD_FEET
    name: str = "coarse"

    def __call__(self, job: MotionJob) -> None:
        job.X = coarse_motion(job.prior, job.traj, job.body, self.steps, self.seed, job.feet, self.hold_feet)
        job.log(f"coarse motion: {len(job.X)} frames from the prior along the planned trajectory")


@dataclass(frozen=True)
class LoadMotion:
    """``job.X`` read from the motion file ``path``."""

    path: str
    name: str = "coarse (resumed)"

    def __call__(self, job: MotionJob) -> None:
        job.X = load_motion(self.path).X
        job.log(f"coarse motion: {len(job.X)} frames from the prior along the planned trajectory")


@dataclass(frozen=True)
class SaveMotion:
    """``job.X`` written to the motion file ``path`` (atomically)."""

    path: str
    name: str = "save coarse"

    def __call__(self, job: MotionJob) -> None:
        save_motion(Motion(job.X), self.path)


@dataclass(frozen=True)
class HoldOwnFeet:
    """Without a footstep plan, the coarse sample's own stances (held while sampling below
    ``hold_feet`` m) as the feet MSDI and the foot lock keep (:func:`.feet.own_feet`)."""

    hold_feet: float = HOLD_FEET
    name: str = "own feet"

    def __call__(self, job: MotionJob) -> None:
        if job.kept is None:
            job.kept = own_feet(job.X, job.body, self.hold_feet, plan_ground(job.traj, job.objects))


@dataclass(frozen=True)
class Optimise:
    """MSDI (:class:`mi_msdi.optimise.msdi.MSDIOptimizer`) from ``job.X`` with ``cfg``, checkpointed
    to ``checkpoint`` (continued from it with ``resume``); reports the last iteration's losses."""

    cfg: MSDIConfig
    checkpoint: str | None = None
    resume: bool = False
    progress: bool = True
    name: str = "msdi"

    def __call__(self, job: MotionJob) -> dict:
        problem = MSDIProblem(
            job.body, job.traj.plan.motion_prompt, job.traj, job.objects, job.prior, footsteps=job.kept
        )
        opt = MSDIOptimizer(problem, self.cfg)
        job.X, job.history = opt.run(job.X, checkpoint=self.checkpoint, resume=self.resume, progress=self.progress)
        job.contact = opt.contact
        last = {
            k: v
            for k, v in (job.history[-1] if job.history else {}).items()
            if k != "iteration" and isinstance(v, float)
        }
        if last:
            job.log("MSDI: " + ", ".join(f"{k} {v:.4g}" for k, v in last.items()))
        return {"iterations": len(job.history), **last}


@dataclass(frozen=True)
class Pass:
    """A hand-written pass over ``job.X`` (:mod:`.passes`; subclasses say which, in :meth:`apply`);
    reports how far it moved the joints (``moved_cm``: :func:`mi_msdi.metrics.evaluate.pass_displacement`)."""

    name: str

    def apply(self, job: MotionJob) -> torch.Tensor:
        raise NotImplementedError

    def __call__(self, job: MotionJob) -> dict:
        before, job.X = job.X, self.apply(job)
        return {"moved_cm": pass_displacement(before, job.X, job.body)}


@dataclass(frozen=True)
class SeatLegs(Pass):
    """Legs bent onto the seat as the planned pelvis goes down (:func:`.passes.seat_legs`)."""

    name: str = "seat_legs"

    def apply(self, job: MotionJob) -> torch.Tensor:
        return seat_legs(job.X, job.body, job.traj)


@dataclass(frozen=True)
class StandOnSupport(Pass):
    """Feet on the top the plan ends on (:func:`.passes.stand_on_support`)."""

    name: str = "stand_on_support"

    def apply(self, job: MotionJob) -> torch.Tensor:
        return stand_on_support(job.X, job.body, job.traj, job.objects)


@dataclass(frozen=True)
class ClearOver(Pass):
    """Feet tucked above an object jumped over (:func:`.passes.clear_over`)."""

    name: str = "clear_over"

    def apply(self, job: MotionJob) -> torch.Tensor:
        return clear_over(job.X, job.body, job.traj, job.objects)


@dataclass(frozen=True)
class FootLock:
    """The final foot lock (:func:`.passes.lock_feet`) with MSDI's contact estimate (when MSDI ran)
    and the feet the job keeps; reports the gait before and after it and how far it moved the joints."""

    name: str = "foot_lock"

    def __call__(self, job: MotionJob) -> dict:
        before = job.X
        job.X, report = lock_feet(job.X, job.body, job.traj, job.objects, job.contact, job.kept)
        job.log(
            "foot lock: skating (OmniControl) {:.3f} -> {:.3f}, planted {:.2f} -> {:.2f}".format(
                report["before"]["skating_omnicontrol"],
                report["after"]["skating_omnicontrol"],
                report["before"]["planted"],
                report["after"]["planted"],
            )
        )
        return {**report, "moved_cm": pass_displacement(before, job.X, job.body)}
