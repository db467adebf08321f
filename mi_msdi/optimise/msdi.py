"""MSDI constrained motion optimisation (paper eq. 11) with Adam on X.

    L = λ_MSDS L_MSDS + λ_traj L_traj + λ_smooth L_smooth + λ_collision L_collision (+ contacts)

Progress bar with every term, gradient clipping, a NaN guard (the step is skipped and counted;
NaN never reaches X), checkpoints every K iterations with exact resume (X, Adam state, RNG),
deterministic for a seed, and ablation switches.
"""

from __future__ import annotations

import io
import os
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from ..assets.objects import SceneObject
from .. import interrupts
from ..io import atomic_write_bytes
from ..body.models import BodyModel
from ..body.motion import body_inputs, join_X, split_X
from ..body.rotations import matrix_to_6d, rotation_6d_to_matrix, rotation_about_y
from ..planning.refine import Trajectory
from ..prior.guidance import MSDS, MSDSConfig
from ..prior.prior import MotionPrior
from . import losses as L


@dataclass
class MSDIWeights:
    msds: float = 1.0
    traj_middle: float = 1.0
    traj_end: float = 10.0
    traj: float = 1.0
    smooth: float = 100.0
    collision: float = 10.0
    feet: float = 5.0
    skate: float = 20.0


@dataclass
class MSDIConfig:
    iterations: int = 150
    lr: float = 0.005
    weights: MSDIWeights = field(default_factory=MSDIWeights)
    msds: MSDSConfig = field(default_factory=lambda: MSDSConfig(samples=1))
    margin: float = 0.01  # ε_c of eq. 10
    use_msds: bool = True
    use_traj: bool = True
    use_smooth: bool = True
    use_collision: bool = True
    use_contacts: bool = True
    grad_clip: float = 1.0
    checkpoint_every: int = 25
    seed: int = 0
    human_points: int = 3000  # vertex subset for the collision test

    def to_dict(self) -> dict:
        return asdict(self)

    def validate(self) -> None:
        """One-line errors for settings that cannot give a result."""
        import math

        if isinstance(self.iterations, bool) or not isinstance(self.iterations, int) or self.iterations < 0:
            raise ValueError(f"iterations = {self.iterations!r}: expected an integer >= 0")
        if not (isinstance(self.lr, (int, float)) and math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"lr = {self.lr!r}: expected a finite learning rate > 0, e.g. 0.005")
        if not (math.isfinite(self.grad_clip) and self.grad_clip > 0):
            raise ValueError(f"grad_clip = {self.grad_clip!r}: expected a finite value > 0")
        if self.checkpoint_every < 1:
            raise ValueError(f"checkpoint_every = {self.checkpoint_every}: expected >= 1")
        for k, v in asdict(self.weights).items():
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"weights.{k} = {v!r}: expected a finite weight >= 0")


@dataclass
class MSDIProblem:
    body: BodyModel
    text: str
    trajectory: Trajectory
    objects: list[SceneObject]
    prior: MotionPrior | None = None
    object_points: int = 10000


def canonical_crop(X: torch.Tensor, body: BodyModel) -> torch.Tensor:
    """Rigidly move a window so that its first pelvis is at x = z = 0 facing +Z (the prior's
    training frame). The reference frame is detached; gradients flow through the motion."""
    t, o6, p6 = split_X(X)
    j0 = body.rest_joints()[0].to(X.dtype)
    with torch.no_grad():
        J = body.joints(*body_inputs(X[:1]))[0]
        lat = J[1] - J[2]
        heading = torch.atan2(-lat[2], lat[0])
        Ry = rotation_about_y(-heading.reshape(1))[0].to(X.dtype)
        c = torch.stack([J[0, 0], torch.zeros((), dtype=X.dtype), J[0, 2]])
    pelvis = (t + j0 - c) @ Ry.T
    return join_X(pelvis - j0, matrix_to_6d(Ry @ rotation_6d_to_matrix(o6)), p6)


class MSDIOptimizer:
    def __init__(self, problem: MSDIProblem, cfg: MSDIConfig | None = None):
        self.p = problem
        self.cfg = cfg or MSDIConfig()
        body = problem.body
        self.rest_pelvis = body.rest_joints()[0].float()
        self.r_plan = torch.tensor(problem.trajectory.pelvis, dtype=torch.float32)
        n = len(self.r_plan)
        w = torch.ones(n, 3)
        w[:, 1] = torch.tensor(problem.trajectory.height_known, dtype=torch.float32)
        self.axis_weight = w
        rv = body.rest_vertices()
        sole = float(rv[:, 1].min())
        rest = body.rest_joints()
        self.rest_foot = float(torch.minimum(rest[10, 1], rest[11, 1]) - sole)
        g = np.random.default_rng(self.cfg.seed)
        self.vidx = torch.from_numpy(np.sort(g.choice(len(rv), min(self.cfg.human_points, len(rv)), replace=False)))
        self.obj_pts = [o.surface_points(problem.object_points, seed=self.cfg.seed)[0] for o in problem.objects]
        self.obj_box = [o.aabb for o in problem.objects]
        self.msds = MSDS(problem.prior, self.cfg.msds) if (problem.prior is not None and self.cfg.use_msds) else None
        if self.msds is not None:
            self.text_emb = problem.prior.embed([problem.text])
        self.support = self._support_heights()

    def _support_heights(self) -> torch.Tensor:
        """Height of what the feet stand on per frame (0 = floor, object top at the end of a
        step/jump onto it), and where foot contact is expected (not mid-air)."""
        tr = self.p.trajectory
        h = torch.zeros(len(tr.pelvis))
        active = torch.ones(len(tr.pelvis))
        plan = tr.plan
        target = next((c.object for c in plan.contacts if c.kind == "feet_on_top"), None)
        if target is not None:
            top = next(o.aabb[1][1] for o in self.p.objects if o.name == target)
            known = torch.tensor(tr.height_known)
            on_top = torch.tensor(np.isclose(tr.pelvis[:, 1], tr.pelvis[-1, 1]) & tr.height_known)
            h[on_top] = float(top)
            active[known & ~on_top] = 0.0  # take-off and flight: no foot contact
        if plan.gait == "sit":
            active[torch.tensor(tr.height_known)] = 0.0
        return h, active

    # -- one evaluation of every term ----------------------------------------------------------
    def terms(self, X: torch.Tensor, it: int, gen: torch.Generator) -> dict[str, torch.Tensor]:
        cfg, W = self.cfg, self.cfg.weights
        body = self.p.body
        inputs = body_inputs(X)
        J = body.joints(*inputs)[:, :22]
        r = X[:, :3] + self.rest_pelvis
        out: dict[str, torch.Tensor] = {}
        zero = X.sum() * 0
        if cfg.use_traj:
            out["traj"] = W.traj * L.trajectory_loss(r, self.r_plan, W.traj_middle, W.traj_end, self.axis_weight)
        if cfg.use_smooth:
            out["smooth"] = W.smooth * (L.smoothness_loss(r) + 0.1 * L.smoothness_loss(J))
        if self.msds is not None:
            win = self.p.prior.window
            n = len(X)
            start = int(torch.randint(0, n - win + 1, (1,), generator=gen)) if n > win else 0
            crop = canonical_crop(X[start:start + win], body)
            res = self.msds(crop, self.text_emb, progress=it / max(1, cfg.iterations - 1), generator=gen)
            out["msds"] = W.msds * res["loss"]
        if cfg.use_collision and self.p.objects:
            total, depth = zero, 0.0
            with torch.no_grad():
                lo = J.min(1).values - 0.25
                hi = J.max(1).values + 0.25
            for k, (pts, (omin, omax)) in enumerate(zip(self.obj_pts, self.obj_box)):
                frames = torch.nonzero(((lo < torch.tensor(omax, dtype=lo.dtype)) &
                                        (hi > torch.tensor(omin, dtype=hi.dtype))).all(1)).flatten()
                if len(frames) == 0:
                    continue
                hp, hn = body.surface_points(*(a[frames] for a in inputs), self.vidx)
                for i in range(len(frames)):
                    c, info = L.collision_loss(hp[i], hn[i], pts, omin, omax, cfg.margin)
                    total = total + c
                    depth = max(depth, info["depth"])
            out["collision"] = W.collision * total
            self.last_depth = depth
        if cfg.use_contacts:
            h, active = self.support
            out["feet"] = W.feet * L.foot_contact_loss(J, h, active, self.rest_foot)
            out["skate"] = W.skate * L.foot_skate_loss(J)
        return out

    # -- the loop ------------------------------------------------------------------------------
    def _step(self, X: torch.Tensor, opt: torch.optim.Optimizer, it: int, gen: torch.Generator) -> dict:
        """One Adam step on X (skipped when the loss or gradient is not finite); its record."""
        opt.zero_grad(set_to_none=True)
        terms = self.terms(X, it, gen)
        loss = sum(terms.values())
        loss.backward()
        rec = {"iteration": it + 1, **{k: float(v.detach()) for k, v in terms.items()}, "total": float(loss.detach())}
        if not torch.isfinite(loss) or not torch.isfinite(X.grad).all():
            rec["skipped"] = 1
            opt.zero_grad(set_to_none=True)
        else:
            torch.nn.utils.clip_grad_norm_([X], self.cfg.grad_clip)
            opt.step()
        return rec

    def run(self, X0: torch.Tensor, checkpoint: str | None = None, resume: bool = False, progress: bool = True,
            stop_after: int | None = None) -> tuple[torch.Tensor, list[dict]]:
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
            st = torch.load(checkpoint, map_location="cpu", weights_only=False)
            with torch.no_grad():
                X.copy_(st["X"])
            opt.load_state_dict(st["opt"])
            gen.set_state(st["gen"])
            torch.set_rng_state(st["torch_rng"])
            start, history = st["iteration"], st["history"]
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=cfg.iterations, initial=start, desc="MSDI", unit="it")
        skipped = sum(h.get("skipped", 0) for h in history)

        def save(done: int) -> None:
            buf = io.BytesIO()
            torch.save({"X": X.detach().clone(), "opt": opt.state_dict(), "gen": gen.get_state(),
                        "torch_rng": torch.get_rng_state(), "iteration": done, "history": history,
                        "config": cfg.to_dict()}, buf)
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
                        raise interrupts.Interrupted(f"interrupted ({flag.pending()}) at MSDI iteration "
                                                     f"{it}/{cfg.iterations}{where}")
                    history.append(self._step(X, opt, it, gen))
                    skipped += history[-1].get("skipped", 0)
                    if bar is not None:
                        bar.update()
                        bar.set_postfix({k: f"{v:.3g}" for k, v in history[-1].items()
                                         if k not in ("iteration", "skipped")})
                    if checkpoint and ((it + 1) % cfg.checkpoint_every == 0 or it + 1 == cfg.iterations):
                        save(it + 1)
                if flag.pending():  # during the last iteration: its checkpoint is saved
                    raise interrupts.Interrupted(f"interrupted ({flag.pending()}) after the last MSDI iteration")
        finally:
            if bar is not None:
                bar.close()
        if skipped:
            print(f"[mi_msdi] MSDI: skipped {skipped} iteration(s) with a non-finite loss or gradient")
        return X.detach(), history
