"""MSDI constrained motion optimisation (paper eq. 11) with Adam on X.

    L = λ_MSDS L_MSDS + λ_traj L_traj + λ_smooth L_smooth + λ_collision L_collision
        + λ_feet L_feet + λ_skate L_skate + λ_heading L_heading + λ_steps L_steps

MSDS runs on the HumanML3D-layout features of a crop of X (one autodiff graph: X -> FK ->
features -> prior). The skate term is weighted by the foot-contact channels of the prior's x̂0
(a running estimate per frame) or, with a footstep plan, by its stance phases, in which case the
steps term holds the ankles and toes on the planned footsteps; the heading term aligns the
body's facing with the plan's; the collision term reads, for mesh objects, the body's points
against the object's signed distance grid (``collision = "sdf"``, one vectorised lookup for every
frame; the paper's eq. 10 on object points and the body's normals is ``"points"`` and stays the
term for 3DGS objects, which have no inside); prescribed pelvis heights are held ``traj_height`` times harder
than the horizontal path; and where the plan prescribes the pelvis height (jumps, steps,
sitting) MSDS does not act on the root height (nor on the joint heights while the feet stand on
an object). Every
``log_grads_every`` iterations the mean |∂term/∂X| on the leg rotations is logged per term.

Progress bar with every term, gradient clipping, a NaN guard (the step is skipped and counted;
NaN never reaches X), checkpoints every K iterations with exact resume (X, Adam state, RNG),
deterministic for a seed, and ablation switches.
"""

from __future__ import annotations

import bisect
import io
import os
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Literal

import numpy as np
import torch

from ..assets.objects import SceneObject
from .. import interrupts
from ..config import MAX_SEED, bounded, check_ranges
from ..io import atomic_write_bytes
from ..body.models import BodyModel
from ..body.motion import body_inputs
from ..planning.footsteps import Footsteps
from ..planning.refine import Trajectory
from ..prior.guidance import MSDS, MSDSConfig
from ..prior.prior import MotionPrior
from ..progress import progress as progress_bar
from . import losses as L
from ..errors import UserError


@dataclass
class MSDIWeights:
    """The λ of every term (threestudio's ``lambda_*``): 0 disables a term (it is not computed)."""

    lambda_msds: float = 1.0  # Motion Score Distillation (eq. 7)
    lambda_traj: float = 1.0  # the root on the planned trajectory (eq. 8), scaling the three below
    lambda_traj_middle: float = 1.0  # eq. 8's λ_middle: frames 2..N-1
    lambda_traj_end: float = 10.0  # eq. 8's λ_end: the first and the last frame
    lambda_traj_height: float = 100.0  # the pelvis height where the plan prescribes it (jumps, steps, sitting)
    lambda_smooth: float = 100.0  # jerk of the root and the joints (eq. 9)
    # body and objects interpenetrating (eq. 10, or the signed distance: MSDIConfig.collision)
    lambda_collision: float = 10.0
    lambda_feet: float = 5.0  # feet on the support under them (no floating, no sinking)
    lambda_skate: float = 500.0  # planted feet do not slide (weighted by the prior's contact channels)
    lambda_heading: float = 2.0  # the body faces where the plan says (hips and shoulders), on every frame
    lambda_steps: float = 100.0  # ankles and toes on the footstep plan (when the problem has one)

    def without(self, *terms: str) -> "MSDIWeights":
        """A copy with the λ of ``terms`` (names of :data:`ABLATIONS` or of single terms) at 0."""
        names = [n for t in terms for n in ABLATIONS.get(t, (t,))]
        unknown = [n for n in names if not hasattr(self, f"lambda_{n}")]
        if unknown:
            raise UserError(
                f"no loss term {unknown[0]!r}; terms: {', '.join(ABLATIONS)} or "
                + ", ".join(f.name[7:] for f in fields(self))
            )
        return replace(self, **{f"lambda_{n}": 0.0 for n in names})


ABLATIONS = {  # the ablation presets (``--no-msds`` ...): the terms each one switches off
    "msds": ("msds",),
    "traj": ("traj",),
    "smooth": ("smooth",),
    "collision": ("collision",),
    "contacts": ("feet", "skate", "steps"),
}


@dataclass
class MSDIConfig:
    iterations: int = bounded(150, ge=0, le=100_000)  # Adam steps on X
    lr: float = bounded(0.005, gt=0, le=10)  # Adam learning rate
    weights: MSDIWeights = field(default_factory=MSDIWeights)
    msds: MSDSConfig = field(default_factory=lambda: MSDSConfig(samples=1))
    margin: float = bounded(0.01, ge=0, le=1)  # ε_c of eq. 10
    grad_clip: float = bounded(1.0, gt=0, le=1e6)  # clip of the gradient norm on X per step
    # iterations between checkpoints (a killed run resumes from the last)
    checkpoint_every: int = bounded(25, ge=1, le=100_000)
    log_grads_every: int = bounded(25, ge=0, le=100_000)  # per-term gradient magnitudes on the leg rotations (0: never)
    # frames of the random crop MSDS scores per iteration (<= the prior's max_len)
    msds_window: int = bounded(80, ge=2, le=10_000)
    seed: int = bounded(0, ge=0, le=MAX_SEED)  # random crops and MSDS noise
    human_points: int = bounded(3000, ge=1, le=1_000_000)  # vertex subset for the collision test
    # object points farther (m) from every body point are outside it (eq. 10 skips them)
    collision_reach: float = bounded(0.2, ge=0, le=10)
    # "sdf": the body's points vs a mesh object's signed distance grid (3DGS objects: points); "points": eq. 10 as in
    # the paper (object surface points vs the body's normals), bench/collision.py
    collision: Literal["sdf", "points"] = "sdf"
    sdf_spacing: float = bounded(0.01, ge=0.001, le=0.1)  # m between the samples of the signed distance grid ("sdf")

    def to_dict(self) -> dict:
        return asdict(self)

    def validate(self) -> None:
        """One-line errors for settings that cannot give a result."""
        import math

        check_ranges(self)
        if self.collision not in ("points", "sdf"):
            raise UserError(f"collision = {self.collision!r}: expected points (eq. 10) or sdf")
        for k, v in asdict(self.weights).items():
            if not (math.isfinite(v) and v >= 0):
                raise UserError(f"weights.{k} = {v!r}: expected a finite weight >= 0")


@dataclass
class MSDIProblem:
    body: BodyModel
    text: str
    trajectory: Trajectory
    objects: list[SceneObject]
    prior: MotionPrior | None = None
    object_points: int = 10000
    footsteps: Footsteps | None = None  # planned feet (mi_msdi.planning.footsteps), or none


def support_heights(traj, supports: dict[str, float]) -> tuple[torch.Tensor, torch.Tensor]:
    """Height (N,) of what the feet stand on per frame of trajectory ``traj`` (0 = the floor; the
    object's top, ``supports`` {name: height}, at the end of a step/jump onto it or at the start of
    a step down from it) and where foot
    contact is expected (N,) (1; 0 in take-off and flight and while sitting down)."""
    h = torch.zeros(len(traj.pelvis))
    active = torch.ones(len(traj.pelvis))
    plan = traj.plan
    known = torch.tensor(traj.height_known)
    # on the top where the planned pelvis is at its height there: the end of a step/jump onto it, the
    # start of a step down from it; between that and the floor (take-off, flight, the step down) no contact
    for kind, at in (("feet_on_top", -1), ("start_on_top", 0)):
        name = plan.contact_object(kind)
        if name is not None:
            on_top = torch.tensor(np.isclose(traj.pelvis[:, 1], traj.pelvis[at, 1]) & traj.height_known)
            h[on_top] = float(supports[name])
            active[known & ~on_top] = 0.0
    if plan.gait == "sit" or plan.contact_kind("jump_over"):
        active[torch.tensor(traj.height_known)] = 0.0  # seated, or the crouch, flight and landing of a jump over
    return h, active


class MSDIOptimizer:
    def __init__(self, problem: MSDIProblem, cfg: MSDIConfig | None = None):
        self.p = problem
        self.cfg = cfg or MSDIConfig()
        body = problem.body
        self.rest_pelvis = body.rest_joints()[0].float()
        self.r_plan = torch.tensor(problem.trajectory.pelvis, dtype=torch.float32)
        n = len(self.r_plan)
        w = torch.ones(n, 3)
        w[:, 1] = self.cfg.weights.lambda_traj_height * torch.tensor(
            problem.trajectory.height_known, dtype=torch.float32
        )
        self.axis_weight = w
        rv = body.rest_vertices()
        sole = float(rv[:, 1].min())
        rest = body.rest_joints()
        self.rest_foot = float(torch.minimum(rest[10, 1], rest[11, 1]) - sole)
        g = np.random.default_rng(self.cfg.seed)
        self.vidx = torch.from_numpy(np.sort(g.choice(len(rv), min(self.cfg.human_points, len(rv)), replace=False)))
        target = problem.trajectory.plan.contact_object("feet_on_top", "pelvis_on_seat", "start_on_top")
        self.supports = {o.name: o.support_height() for o in problem.objects if o.name == target}
        self.obj_box = [o.aabb for o in problem.objects]
        self.obj_sdf = [
            L.SignedDistanceGrid.of_mesh(o.mesh.vertices, o.mesh.faces, self.cfg.sdf_spacing)
            if self.cfg.collision == "sdf" and o.mesh is not None and self.cfg.weights.lambda_collision > 0
            else None
            for o in problem.objects
        ]
        self.obj_pts = [
            self._obstacle_points(o, problem.object_points)
            if sdf is None and self.cfg.weights.lambda_collision > 0
            else None
            for o, sdf in zip(problem.objects, self.obj_sdf)
        ]
        self.msds = (
            MSDS(problem.prior, self.cfg.msds, body)
            if (problem.prior is not None and self.cfg.weights.lambda_msds > 0)
            else None
        )
        if self.msds is not None:  # one text, or each stage's for the crops centred in it
            stages = problem.trajectory.stages or [(0, problem.text)]
            self.stage_starts = [k for k, _ in stages]
            self.stage_emb = [problem.prior.embed([t]) for _, t in stages]
        self.support = support_heights(problem.trajectory, self.supports)
        self.heading_plan = torch.tensor(np.asarray(problem.trajectory.heading), dtype=torch.float32)
        self.contact = None  # (N,4) running contact estimate, set from the first X seen
        self.planned_feet = None  # (ankle (N,2,3), toe (N,2,3), weight (N,2)) of the footstep plan
        fs = problem.footsteps
        if fs is not None:  # the plan says where the feet are: its stance is the contact estimate
            h, active = self.support  # and a run's flight (no foot on the ground) holds no foot on the floor
            self.support = (h, active * torch.as_tensor(np.asarray(fs.stance).any(1), dtype=torch.float32))
            held = torch.as_tensor(fs.weight, dtype=torch.float32)
            self.planned_feet = tuple(torch.as_tensor(a, dtype=torch.float32) for a in (fs.ankle, fs.toe)) + (held,)
            st = torch.as_tensor(fs.stance, dtype=torch.float32) * held
            self.contact = st[:, [0, 0, 1, 1]] * self.support[1][:, None]
        self.feature_weight = self._msds_feature_weight()

    def _msds_feature_weight(self) -> torch.Tensor:
        """(N,263): 0 on the root height where the plan prescribes it (flight, steps, sitting),
        and on every joint height there and while the feet stand on an object: HumanML3D's joint
        positions keep their height above the floor, so the prior would pull a seated or raised
        body back to standing height through them (measured: a seated pelvis 0.14 m above the
        plan)."""
        from ..body import features as hml

        n = len(self.r_plan)
        w = torch.ones(n, hml.DIM)
        known = torch.tensor(self.p.trajectory.height_known)
        w[known, 3] = 0.0
        free = (self.support[0] > 0) | known
        ys = torch.arange(hml.RIC.start + 1, hml.RIC.stop, 3)
        w[free.nonzero().flatten()[:, None], ys[None]] = 0.0
        return w

    def _init_contact(self, X: torch.Tensor) -> None:
        from ..body import features as hml

        with torch.no_grad():
            self.contact = hml.motion_to_features(X, self.p.body)[:, hml.CONTACTS].clone()
        self.contact *= self.support[1][:, None]  # no contact in flight

    def _obstacle_points(self, o, count: int) -> np.ndarray:
        """Eq. 10's object surface points (collision = points, or a 3DGS object), less the support
        surface the body is meant to touch (the seat, the top)."""
        pts, nrm = o.surface_points(count, seed=self.cfg.seed)
        if o.name in self.supports:
            touch = (np.abs(pts[:, 1] - self.supports[o.name]) < 0.03) & (nrm[:, 1] > 0.7)
            pts = pts[~touch]
        return pts

    # -- one evaluation of every term ----------------------------------------------------------
    def terms(self, X: torch.Tensor, it: int, gen: torch.Generator) -> dict[str, torch.Tensor]:
        cfg, W = self.cfg, self.cfg.weights
        body = self.p.body
        inputs = body_inputs(X)
        J = body.joints(*inputs)[:, :22]
        r = X[:, :3] + self.rest_pelvis
        out: dict[str, torch.Tensor] = {}
        zero = X.sum() * 0
        if W.lambda_traj > 0:
            out["traj"] = W.lambda_traj * L.trajectory_loss(
                r, self.r_plan, W.lambda_traj_middle, W.lambda_traj_end, self.axis_weight
            )
        if W.lambda_smooth > 0:
            out["smooth"] = W.lambda_smooth * (L.smoothness_loss(r) + 0.1 * L.smoothness_loss(J))
        if self.contact is None:
            self._init_contact(X.detach())
        if self.msds is not None:
            from ..body import features as hml

            win = min(cfg.msds_window, self.p.prior.max_len, len(X))
            n = len(X)
            start = int(torch.randint(0, n - win + 1, (1,), generator=gen)) if n > win else 0
            emb = self.stage_emb[bisect.bisect_right(self.stage_starts, start + win // 2) - 1]
            res = self.msds(
                X[start : start + win],
                emb,
                progress=it / max(1, cfg.iterations - 1),
                generator=gen,
                feature_weight=self.feature_weight[start : start + win],
            )
            out["msds"] = W.lambda_msds * res["loss"]
            if self.planned_feet is None:
                with torch.no_grad():  # the prior's view of which feet are planted, as a running estimate
                    c = res["x0"][0, :, hml.CONTACTS].clamp(0, 1) * self.support[1][start : start + win, None]
                    self.contact[start : start + win] = 0.7 * self.contact[start : start + win] + 0.3 * c
        if W.lambda_collision > 0 and self.p.objects:
            total = zero
            with torch.no_grad():
                lo = J.min(1).values - 0.25
                hi = J.max(1).values + 0.25
            for o, pts, (omin, omax), sdf in zip(self.p.objects, self.obj_pts, self.obj_box, self.obj_sdf):
                frames = torch.nonzero(
                    ((lo < torch.tensor(omax, dtype=lo.dtype)) & (hi > torch.tensor(omin, dtype=hi.dtype))).all(1)
                ).flatten()
                if len(frames) == 0:
                    continue
                if sdf is not None:  # touching the support (the seat, the top) is the point: no margin there
                    margin = 0.0 if o.name in self.supports else cfg.margin
                    total = total + self._sdf_collision(inputs, frames, sdf, margin)
                else:
                    hp, hn = body.surface_points(*(a[frames] for a in inputs), self.vidx)
                    total = total + L.collision_loss(hp, hn, pts, omin, omax, cfg.margin, cfg.collision_reach)[0]
            out["collision"] = W.lambda_collision * total
        h, active = self.support
        if W.lambda_feet > 0:
            out["feet"] = W.lambda_feet * L.foot_contact_loss(J, h, active, self.rest_foot)
        if W.lambda_skate > 0:
            out["skate"] = W.lambda_skate * L.foot_skate_loss(J, self.contact)
        if self.planned_feet is not None and W.lambda_steps > 0:
            out["steps"] = W.lambda_steps * L.footstep_loss(J, *self.planned_feet)
        if W.lambda_heading > 0:
            out["heading"] = W.lambda_heading * L.heading_loss(J, self.heading_plan)
        return out

    def _sdf_collision(self, inputs, frames: torch.Tensor, sdf: L.SignedDistanceGrid, margin: float) -> torch.Tensor:
        """:func:`losses.sdf_collision_loss` of the collision points in ``frames``, with the
        gradient graph built only where the hinge is active: a no-grad pass finds the frames and
        points closer than ``margin`` to the object, and only those frames x points are posed again
        with autograd (the others add exactly 0 to the sum and to its gradient)."""
        with torch.no_grad():
            near = sdf(self.p.body.posed_points(*(a[frames] for a in inputs), self.vidx)) < margin  # (F,M)
        f, v = near.any(1), near.any(0)
        if not f.any():
            return inputs[0].sum() * 0
        hp = self.p.body.posed_points(*(a[frames[f]] for a in inputs), self.vidx[v])
        return L.sdf_collision_loss(hp, sdf, margin)[0]

    LEG_COLUMNS = torch.tensor([9 + (j - 1) * 6 + k for j in (1, 2, 4, 5, 7, 8, 10, 11) for k in range(6)])

    def _leg_grads(self, terms: dict[str, torch.Tensor], X: torch.Tensor) -> dict[str, float]:
        """Mean |∂term/∂X| over the leg-joint rotation columns, per term (what each term does to the
        legs; logged in history.json)."""
        out = {}
        for k, v in terms.items():
            if not v.requires_grad:
                continue
            (g,) = torch.autograd.grad(v, X, retain_graph=True, allow_unused=True)
            out[k] = 0.0 if g is None else float(g[:, self.LEG_COLUMNS].abs().mean())
        return out

    # -- the loop ------------------------------------------------------------------------------
    def _step(self, X: torch.Tensor, opt: torch.optim.Optimizer, it: int, gen: torch.Generator) -> dict:
        """One Adam step on X (skipped when the loss or gradient is not finite); its record."""
        opt.zero_grad(set_to_none=True)
        terms = self.terms(X, it, gen)
        loss = sum(terms.values())
        rec = {"iteration": it + 1, **{k: float(v.detach()) for k, v in terms.items()}, "total": float(loss.detach())}
        if self.cfg.log_grads_every and it % self.cfg.log_grads_every == 0:
            rec["leg_grad"] = self._leg_grads(terms, X)
        loss.backward()
        if not torch.isfinite(loss) or not torch.isfinite(X.grad).all():
            rec["skipped"] = 1
            opt.zero_grad(set_to_none=True)
        else:
            torch.nn.utils.clip_grad_norm_([X], self.cfg.grad_clip)
            opt.step()
        return rec

    def run(
        self,
        X0: torch.Tensor,
        checkpoint: str | None = None,
        resume: bool = False,
        progress: bool = True,
        stop_after: int | None = None,
    ) -> tuple[torch.Tensor, list[dict]]:
        """Optimise from X0. With ``checkpoint``, state is saved every ``checkpoint_every``
        iterations; ``resume`` continues from it. ``stop_after`` ends early (tests: interrupt)."""
        cfg = self.cfg
        torch.manual_seed(cfg.seed)
        X = X0.detach().clone().requires_grad_(True)
        opt = torch.optim.Adam([X], lr=cfg.lr)
        gen = torch.Generator().manual_seed(cfg.seed)
        history: list[dict] = []
        start = 0
        if resume and checkpoint and os.path.isfile(checkpoint):
            from ..safeload import load_torch

            st = load_torch(checkpoint, "MSDI checkpoint (--resume)")
            with torch.no_grad():
                X.copy_(st["X"])
            opt.load_state_dict(st["opt"])
            gen.set_state(st["gen"])
            torch.set_rng_state(st["torch_rng"])
            start, history = st["iteration"], st["history"]
            self.contact = st.get("contact")
        bar = progress_bar(cfg.iterations, "MSDI", "it", initial=start, enabled=progress)
        skipped = sum(h.get("skipped", 0) for h in history)

        def save(done: int) -> None:
            buf = io.BytesIO()
            torch.save(
                {
                    "X": X.detach().clone(),
                    "opt": opt.state_dict(),
                    "gen": gen.get_state(),
                    "torch_rng": torch.get_rng_state(),
                    "iteration": done,
                    "history": history,
                    "contact": self.contact,
                    "config": cfg.to_dict(),
                },
                buf,
            )
            atomic_write_bytes(checkpoint, buf.getvalue())

        try:
            with interrupts.deferred() as flag:
                for it in range(start, cfg.iterations):
                    if stop_after is not None and it >= stop_after:
                        break
                    if flag.pending():
                        if checkpoint:
                            save(it)
                        where = f"; checkpoint saved in {os.path.dirname(checkpoint)}" if checkpoint else ""
                        raise interrupts.Interrupted(
                            f"interrupted ({flag.pending()}) at MSDI iteration {it}/{cfg.iterations}{where}"
                        )
                    history.append(self._step(X, opt, it, gen))
                    skipped += history[-1].get("skipped", 0)
                    bar.update()
                    bar.set_postfix(
                        {k: f"{v:.3g}" for k, v in history[-1].items() if k not in ("iteration", "skipped", "leg_grad")}
                    )
                    if checkpoint and ((it + 1) % cfg.checkpoint_every == 0 or it + 1 == cfg.iterations):
                        save(it + 1)
                if flag.pending():  # during the last iteration: its checkpoint is saved
                    raise interrupts.Interrupted(f"interrupted ({flag.pending()}) after the last MSDI iteration")
        finally:
            bar.close()
        if skipped:
            print(f"[mi_msdi] MSDI: skipped {skipped} iteration(s) with a non-finite loss or gradient")
        return X.detach(), history
