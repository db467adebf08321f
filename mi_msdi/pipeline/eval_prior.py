"""Evaluation of a motion prior (``mi-msdi eval-prior``; small settings in the tests).

1. Denoising error at several t on held-out real windows vs the same windows corrupted (joint
   jitter, foot sliding, frozen limbs): a useful prior reconstructs real motion better.
2. MSDS on a corrupted held-out window moves it toward the clean one (distance and jerk fall)
   without collapsing it to a static pose.
3. Statistics of samples (foot skating, jerk, penetration, floating, knee hyperextension) beside
   the same numbers for the training data.
4. Per activity (walk, turn, run, sit, stand, climb, jump; :func:`activity_table`, where the
   corpus labels them): the Fréchet distance between per-frame feature statistics (263-d,
   each channel in units of its spread over real training windows) of samples and of held-out
   real windows, beside the same distance between as many training windows as there are samples
   and the held-out ones (the floor a prior can reach at that count: the distance is biased upward
   when few motions estimate it, so a floor from more windows than samples would be too low), the
   samples' diversity, arm and torso figures against the real ones, foot skating, and the hips'
   largest yaw change per frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..body.models import BodyModel, MannequinBody
from ..body.motion import joint_positions
from ..metrics import motion as M
from ..prior.guidance import MSDS, MSDSConfig
from ..prior.prior import MotionPrior
from ..config import MAX_SEED, bounded, check_ranges
from ..errors import UserError


def corrupt(X: torch.Tensor, kind: str, seed: int = 0) -> torch.Tensor:
    """A corrupted copy of a window X (N,135)."""
    g = torch.Generator().manual_seed(seed)
    Y = X.clone()
    if kind == "jitter":  # per-frame noise on every joint rotation
        Y[:, 9:] += 0.15 * torch.randn(Y[:, 9:].shape, generator=g)
    elif kind == "sliding":  # the root drifts sideways at 1 m/s and shakes
        n = len(Y)
        Y[:, 0] += torch.linspace(0, n / 20.0, n) + 0.03 * torch.randn(n, generator=g)
    elif kind == "frozen":  # arms and legs stop moving
        for j in (1, 2, 4, 5, 16, 17, 18, 19):
            Y[:, 9 + (j - 1) * 6 : 9 + j * 6] = Y[:1, 9 + (j - 1) * 6 : 9 + j * 6]
    else:
        raise UserError(f"unknown corruption {kind!r}")
    return Y


@torch.no_grad()
def denoising_error(
    prior: MotionPrior,
    X: torch.Tensor,
    texts: list[str],
    ts=(50, 200, 500),
    seed: int = 0,
    body: BodyModel | None = None,
) -> dict[int, float]:
    """Mean squared x0 error (normalised feature units) of the denoiser on windows X (B,N,135)."""
    x = prior.features(X, body or MannequinBody())
    emb = prior.embed(texts)
    g = torch.Generator().manual_seed(seed)
    out = {}
    for t in ts:
        tt = torch.full((len(x),), t, dtype=torch.long)
        noise = torch.randn(x.shape, generator=g)
        x0 = prior.denoise(prior.schedule.q_sample(x, tt, noise), tt, emb, guidance=1.0)
        out[t] = float(((x0 - x) ** 2).mean())
    return out


def msds_repair(
    prior: MotionPrior,
    X: torch.Tensor,
    text: str,
    steps: int = 60,
    lr: float = 0.005,
    seed: int = 0,
    cfg: MSDSConfig | None = None,
    body: BodyModel | None = None,
) -> torch.Tensor:
    """MSDS alone on a window X (N,135) (Adam on X through the features), with the root
    translation held, as the trajectory term holds it in MSDI."""
    guide = MSDS(prior, cfg or MSDSConfig(samples=2, t_range=(0.02, 0.98), t_range_end=(0.02, 0.2)), body)
    Y = X.clone().requires_grad_(True)
    opt = torch.optim.Adam([Y], lr=lr)
    g = torch.Generator().manual_seed(seed)
    emb = prior.embed([text])
    for i in range(steps):
        opt.zero_grad()
        guide(Y, emb, progress=i / max(1, steps - 1), generator=g)["loss"].backward()
        Y.grad[:, :3] = 0.0
        opt.step()
    return Y.detach()


@dataclass
class EvalOptions:
    windows: int = bounded(16, ge=1, le=100_000)  # held-out windows to denoise
    length: int = bounded(80, ge=1, le=100_000)  # frames per evaluated window (held-out segments are cropped to it)
    samples: int = bounded(100, ge=1, le=100_000)  # motions to sample
    msds_steps: int = bounded(60, ge=1, le=100_000)  # Adam steps of MSDS alone on the jittered windows
    sample_steps: int = bounded(50, ge=1, le=1000)  # DDIM steps per sample
    seed: int = bounded(0, ge=0, le=MAX_SEED)  # seed of the corruptions and samples
    # samples per activity for the per-activity table (0: no table); the floor uses as many real windows
    activity_samples: int = bounded(32, ge=0, le=100_000)

    def __post_init__(self):
        try:
            check_ranges(self)
        except ValueError as e:
            raise UserError(f"eval-prior: {e}") from None


def evaluate_prior(
    prior: MotionPrior, corpus: str, opts: EvalOptions | None = None, body: BodyModel | None = None
) -> dict:
    opts = opts or EvalOptions()
    body = body or MannequinBody()
    d = np.load(corpus)
    L = opts.length
    held = np.flatnonzero(d["holdout"] & (d["lengths"] >= L))[: opts.windows]
    if len(held) == 0:
        raise UserError(f"{corpus}: no held-out segments of {L} frames or more")
    X = torch.from_numpy(d["X"][held][:, :L])
    texts = [t.split("|")[0] for t in d["texts"][held]]
    report: dict = {"held_out_windows": len(held), "window": L, "denoising": {}}
    clean = denoising_error(prior, X, texts, seed=opts.seed, body=body)
    report["denoising"]["clean"] = clean
    for kind in ("jitter", "sliding", "frozen"):
        Xc = torch.stack([corrupt(x, kind, seed=i) for i, x in enumerate(X)])
        report["denoising"][kind] = denoising_error(prior, Xc, texts, seed=opts.seed, body=body)
    # MSDS repair of jittered held-out windows (means over up to 4 windows)
    J = lambda Y: joint_positions(Y, body)  # noqa: E731
    rows = []
    for x0, txt in list(zip(X, texts))[:4]:
        bad = corrupt(x0, "jitter")
        fixed = msds_repair(prior, bad, txt, steps=opts.msds_steps, seed=opts.seed, body=body)
        with torch.no_grad():
            dist = lambda A, B: float((J(A) - J(B)).norm(dim=-1).mean())  # noqa: E731
            rows.append(
                {
                    "distance_before": dist(bad, x0),
                    "distance_after": dist(fixed, x0),
                    "jerk_clean": M.jerk(J(x0)),
                    "jerk_before": M.jerk(J(bad)),
                    "jerk_after": M.jerk(J(fixed)),
                    "pose_variation_clean": M.pose_variation(x0),
                    "pose_variation_after": M.pose_variation(fixed),
                }
            )
    report["msds_repair"] = {
        "text": f"{len(rows)} held-out windows",
        **{k: float(np.mean([r[k] for r in rows])) for k in rows[0]},
        "windows_closer": int(sum(r["distance_after"] < r["distance_before"] for r in rows)),
    }
    # samples vs training data
    if opts.samples:
        train_idx = np.flatnonzero(~d["holdout"] & (d["lengths"] >= L))
        rng = np.random.default_rng(opts.seed)
        pick = rng.choice(train_idx, size=min(opts.samples, len(train_idx)), replace=False)
        all_texts = d["texts"]
        prompts = [all_texts[i].split("|")[0] for i in pick]
        S = prior.sample(prompts, frames=L, steps=opts.sample_steps, seed=opts.seed, body=body)
        stats = lambda Xs: {
            k: float(np.mean([M.summary(J(x), x)[k] for x in Xs]))  # noqa: E731
            for k in ("jerk", "foot_skating", "penetration", "floating", "joint_limit_violations", "pose_variation")
        }
        with torch.no_grad():
            report["samples"] = stats(S)
            report["training_data"] = stats(torch.from_numpy(d["X"][pick][:, :L]))
        report["samples"]["count"] = len(S)
    if opts.activity_samples and "activity" in d.files:
        report["activities"] = activity_table(prior, corpus, opts.activity_samples, opts.sample_steps, opts.seed, body)
    return report


EVAL_ACTIVITIES = ("walk", "turn", "run", "sit", "stand", "climb", "jump")


def _frames(prior: MotionPrior, X: torch.Tensor, lengths, body: BodyModel) -> np.ndarray:
    """Every valid frame's features of windows X (B,N,135): (sum of lengths, 263)."""
    with torch.no_grad():
        f = prior.features(X, body).numpy()
    return np.concatenate([w[:n] for w, n in zip(f, lengths)])


FLOOR_DRAWS = 4
"""Draws of training windows whose Fréchet distances to the held-out ones are averaged into a floor."""


def matched_floor(
    frames_of, train: np.ndarray, real_held: np.ndarray, count: int, rng: np.random.Generator, draws: int = FLOOR_DRAWS
) -> tuple[float, float]:
    """The real-vs-real floor of a Fréchet distance estimated from ``count`` motions: mean and std
    over ``draws`` draws of ``count`` training windows (indices ``train``; ``frames_of(idx)`` gives
    their per-frame feature rows) of the distance to the held-out rows ``real_held``. The distance
    between Gaussians fitted to few motions is biased upward (Chong & Forsyth 2020), so the floor
    is measured at the same count as the samples it is compared with."""
    n = min(count, len(train))
    fds = [M.frechet_distance(frames_of(np.sort(rng.choice(train, n, replace=False))), real_held) for _ in range(draws)]
    return float(np.mean(fds)), float(np.std(fds))


class FeatureSpace:
    """Per-frame features of motions in the units of the per-activity Fréchet distances: the
    prior's 263-d features of each frame, each channel divided by its std over up to 256 real
    training windows of all activities of ``corpus`` (so that no channel group dominates), the
    channels the data never moves (the rigidly placed toes', head's and hands' rotations) dropped.
    ``rng`` draws those training windows."""

    def __init__(
        self, prior: MotionPrior, corpus: str, body: BodyModel | None = None, rng: np.random.Generator | None = None
    ):
        self.prior, self.body = prior, body or MannequinBody()
        self.data = d = np.load(corpus)
        if "activity" not in d:
            raise UserError(
                f"{corpus}: no activity labels (built before 2026-12-23); rebuild it with `mi-msdi build-corpus`"
            )
        rng = rng or np.random.default_rng(0)
        ref = np.flatnonzero(~d["holdout"])
        ref = np.sort(rng.choice(ref, min(256, len(ref)), replace=False))
        scale = _frames(prior, torch.from_numpy(d["X"][ref]), d["lengths"][ref], self.body).std(0)
        self.live = scale > 1e-4
        self.scale = np.where(self.live, scale, 1.0)

    def without_rotations(self) -> np.ndarray:
        """(D,) bool: the columns of :meth:`of`'s rows that are not joint rotations (root, joint
        positions, velocities, foot contacts: what the joints' paths show; a rotation about a bone
        moves no joint)."""
        from ..body.features import ROT

        ch = np.flatnonzero(self.live)
        return (ch < ROT.start) | (ch >= ROT.stop)

    def of(self, X: torch.Tensor, lengths) -> np.ndarray:
        """Motions X (B,N,135), each valid for its first ``lengths[b]`` frames -> (sum of lengths, D) rows."""
        return (_frames(self.prior, X, lengths, self.body) / self.scale)[:, self.live]

    def corpus_rows(self, idx) -> np.ndarray:
        """The rows of the corpus's segments ``idx``."""
        d = self.data
        return self.of(torch.from_numpy(d["X"][idx]), d["lengths"][idx])

    def held_out(self, activity: str) -> np.ndarray:
        """Indices of the held-out segments labelled ``activity``."""
        d = self.data
        return np.flatnonzero((d["activity"] == activity) & d["holdout"])


def activity_table(
    prior: MotionPrior,
    corpus: str,
    samples: int = 32,
    steps: int = 50,
    seed: int = 0,
    body: BodyModel | None = None,
    activities=EVAL_ACTIVITIES,
) -> list[dict]:
    """One row per activity with held-out real segments in ``corpus`` (its ``activity`` labels):
    ``fd`` (``samples`` samples vs up to 32 held-out segments; per-frame features in the units of
    :class:`FeatureSpace`), ``fd_floor`` and
    ``fd_floor_std`` (:func:`matched_floor`: as many training windows as samples vs the same
    held-out segments), ``fd_ratio``, ``diversity`` (mean distance between the samples' mean
    feature vectors, beside the real ones'), pose figures (samples, real) and the samples' foot
    skating. Sample k takes the first caption of held-out segment k (cycling over them in a
    seeded order) and the held-out segments' median length."""
    body = body or MannequinBody()
    rng = np.random.default_rng(seed)
    space = FeatureSpace(prior, corpus, body, rng)
    d = space.data
    frames_of = space.corpus_rows

    rows = []
    for act in activities:
        held = space.held_out(act)
        train = np.flatnonzero((d["activity"] == act) & ~d["holdout"])
        if len(held) == 0 or len(train) == 0:
            continue
        h = held if len(held) <= 32 else np.sort(rng.choice(held, 32, replace=False))
        real_h = frames_of(h)
        order = rng.permutation(held)
        pick = order[np.arange(samples) % len(order)]
        prompts = [d["texts"][i].split("|")[0] for i in pick]
        L = int(np.median(d["lengths"][held]))
        S = torch.cat([prior.sample(p, frames=L, steps=steps, seed=seed + k, body=body) for k, p in enumerate(prompts)])
        gen = space.of(S, [L] * len(S))
        floor, floor_std = matched_floor(frames_of, train, real_h, len(S), rng)
        with torch.no_grad():
            Js = [joint_positions(x, body) for x in S]
            Jr = [joint_positions(torch.from_numpy(d["X"][i][: d["lengths"][i]]), body) for i in h]

        def spread(F, lengths):
            means, at = [], 0
            for n in lengths:
                means.append(F[at : at + n].mean(0))
                at += n
            m = np.stack(means)
            return (
                float(np.mean([np.linalg.norm(a - b) for i, a in enumerate(m) for b in m[i + 1 :]]))
                if len(m) > 1
                else 0.0
            )

        def fig(Js_):  # the median over motions of each figure
            each = [M.pose_figures(j) for j in Js_]
            return {k: float(np.median([e[k] for e in each])) for k in each[0]}

        fd = M.frechet_distance(gen, real_h)
        rows.append(
            {
                "activity": act,
                "held_out": int(len(held)),
                "samples": len(S),
                "fd": fd,
                "fd_floor": floor,
                "fd_floor_std": floor_std,
                "floor_windows": int(min(len(S), len(train))),
                "fd_ratio": fd / max(floor, 1e-9),
                "diversity": spread(gen, [L] * len(S)),
                "diversity_real": spread(real_h, d["lengths"][h]),
                "pose": fig(Js),
                "pose_real": fig(Jr),
                "skating": float(np.mean([M.foot_skating(j) for j in Js])),
                "skating_real": float(np.mean([M.foot_skating(j) for j in Jr])),
            }
        )
    return rows


def format_activity_table(rows: list[dict]) -> str:
    head = (
        "| activity | held-out | samples | FD | floor (± std) | FD / floor | diversity (real) | elbow ° (real) | upper arm p95 ° "
        "(real) | twist p95 ° (real) | hip yaw step max ° (real) | skating (real) |"
    )
    out = [head, "|---|" + "---:|" * 11]
    for r in rows:
        p, q = r["pose"], r["pose_real"]
        out.append(
            f"| {r['activity']} | {r['held_out']} | {r['samples']} | {r['fd']:.1f} | {r['fd_floor']:.1f} "
            f"(± {r.get('fd_floor_std', 0.0):.1f}) | {r['fd_ratio']:.2f} | "
            f"{r['diversity']:.1f} ({r['diversity_real']:.1f}) | {p['elbow_flexion_median']:.0f} "
            f"({q['elbow_flexion_median']:.0f}) | {p['upper_arm_p95']:.0f} ({q['upper_arm_p95']:.0f}) | "
            f"{p['twist_p95']:.0f} ({q['twist_p95']:.0f}) | {p['hip_yaw_step_max']:.0f} "
            f"({q['hip_yaw_step_max']:.0f}) | {r['skating']:.3f} ({r['skating_real']:.3f}) |"
        )
    return "\n".join(out)


def export_eval_windows(corpus: str, out: str, count: int = 8, length: int = 80) -> None:
    """Write ``count`` held-out windows (X (count,length,135) and their first texts) for the tests
    that check the shipped prior (``mi_msdi/data/prior_eval_windows.npz``)."""
    import io

    from ..io import atomic_write_bytes

    d = np.load(corpus)
    held = np.flatnonzero(d["holdout"] & (d["lengths"] >= length))[:count]
    buf = io.BytesIO()
    np.savez_compressed(
        buf,
        X=d["X"][held][:, :length].astype(np.float32),
        texts=np.asarray([t.split("|")[0] for t in d["texts"][held]]),
        names=d["names"][held],
    )
    atomic_write_bytes(out, buf.getvalue())


def format_report(r: dict) -> str:
    lines = [f"held-out windows: {r['held_out_windows']}", "denoising error (normalised MSE) at t:"]
    for k, v in r["denoising"].items():
        lines.append(f"  {k:>8}: " + "  ".join(f"t={t}: {e:.4f}" for t, e in v.items()))
    m = r["msds_repair"]
    lines.append(
        f"MSDS repair ({m['text']}, {m['windows_closer']} closer): distance {m['distance_before']:.4f} -> {m['distance_after']:.4f} m, "
        f"jerk {m['jerk_before']:.1f} -> {m['jerk_after']:.1f} (clean {m['jerk_clean']:.1f}), "
        f"pose variation {m['pose_variation_after']:.3f} (clean {m['pose_variation_clean']:.3f})"
    )
    if "samples" in r:
        lines.append(f"{'metric':>24} {'samples':>10} {'training':>10}")
        for k in r["training_data"]:
            lines.append(f"{k:>24} {r['samples'][k]:>10.4f} {r['training_data'][k]:>10.4f}")
    if r.get("activities"):
        lines += [
            "",
            "per activity (samples vs held-out real windows; floor = as many training windows as samples vs held-out real, mean of 4 draws):",
            format_activity_table(r["activities"]),
        ]
    return "\n".join(lines)
