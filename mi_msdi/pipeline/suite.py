"""The evaluation suite (``mi-msdi eval --suite``): nineteen prompts in the paper's style, each run as
MSDI and its ablations, written as a markdown table, a CSV and a bar chart PNG (paper Fig. 3
style: one panel per metric, one bar per variant, averaged over prompts), with the time per run.
With ``--seeds K`` (K ≥ 2) each prompt and variant runs K times, and the per-prompt comparison
gains the Fréchet distance of the K motions to held-out real captures (:func:`prompt_distances`).
"""

from __future__ import annotations

import csv
import io
import json
import os
from dataclasses import dataclass, replace

import numpy as np

from ..io import atomic_write_bytes
from .batch import RayOptions, run_batch
from ..config import bounded
from ..errors import UserError

PROMPTS = [
    ("walk four meters toward a table two meters away", "table"),
    ("walk around the table", "table"),
    ("jump onto the box", "box"),
    ("step onto the step", "step"),
    ("sit on the chair", "chair"),
    ("run past the sofa", "sofa"),
    ("walk to the chair", "chair"),
    ("walk away from the box", "box"),
    ("stand next to the sofa", "sofa"),
    ("climb onto the platform", "platform"),
    ("walk slowly to the table", "table"),  # a manner: the plan's pace and the prompt's word
    ("walk to the chair, sit down, then stand up", "chair"),  # a sit held, then a stand-up
    ("walk backwards toward the chair and sit down", "chair"),  # facing: backs up to the seat
    ("walk to the table and back", "table"),  # a path shape: there and back
    ("walk in a zig-zag toward the box", "box"),  # a path shape: side to side
    ("walk to the box and jump over it", "box"),  # an action over an object
    ("walk in a curve to the box", "box"),  # a path shape: a bow to one side
    ("walk along the table", "table"),  # a path that follows an object
    ("step off the box", "box"),  # starts on a top and comes down
]
VARIANTS = {  # name: GenerateOptions fields to change ("msdi": MSDIConfig fields; "off": loss terms at λ = 0)
    "MSDI": {},
    "no-msds": {"off": ["msds"]},
    "no-collision": {"off": ["collision"]},
    "no-footsteps": {"footsteps": False},
    "one-prompt": {"stage_prompts": False},
    "prior-only": {"prior_only": True},
}
METRICS = [
    "planted",
    "steps_per_s",
    "skating_omnicontrol",
    "foot_skating",
    "heading_error_deg",
    "object_penetration_max",
    "floor_penetration_max",
    "end_error_3d",
    "frozen_legs",
    "plausibility",
    "prior_denoising_error",
    "jerk",
    "pose_variation",
    "trajectory_error",
    "seconds",
]
PASSES = [
    "seat_legs (coarse)",
    "seat_legs",
    "stand_on_support",
    "clear_over",
    "foot_lock",
]  # the hand-written passes of generate
MOVED = [f"moved {p} {k}" for p in PASSES for k in ("mean_cm", "max_cm")]  # how far each moved the joints
PLAN = [
    ("cruise_speed", "m/s"),
    ("backward_share", ""),
    ("turn", "deg"),
    ("side_changes", ""),
    ("bow", "m"),
]  # planned vs done (metrics.json "plan")
DONE = ["pelvis_drop", "pelvis_low_s", "pelvis_rise_end", "lower_foot_up_max"]  # what happened (sits, stand-ups, jumps)
PAIRS = [tuple(f"plan {k}_{w}" + ("_deg" if u == "deg" else "") for w in ("planned", "done")) for k, u in PLAN]
PLAN_KEYS = [k for pair in PAIRS for k in pair] + [f"plan {k}" for k in DONE]
CONTACT = [
    "feet_above_support",
    "pelvis_above_seat",
    "seat_gap",
    "pelvis_surface_above_seat",
]  # only for the prompts with such a contact
# MSDI against prior-only, per prompt: which way is better, and within what the two count the same
# (a penetration of 0.3 mm against none is no difference a viewer sees, nor one the Gaussians-only
# objects' 20,000 surface points in metrics.evaluate.object_depth resolve)
COMPARE = {
    "skating_omnicontrol": ("lower", 0.005),
    "planted": ("higher", 0.005),
    "object_penetration_max": ("lower", 0.001),
}


@dataclass
class SuiteOptions(RayOptions):
    """The suite's settings (``mi-msdi eval --suite``): cheaper runs than ``generate``'s defaults,
    on Ray as ``mi-msdi batch`` (:class:`~mi_msdi.pipeline.batch.RayOptions`)."""

    out: str = "out/suite"  # output folder: one run per prompt and variant, suite.md, suite.csv, suite.png
    iterations: int = bounded(100, ge=0, le=100_000)  # MSDI iterations per run
    res: int = bounded(128, ge=8, le=4096)  # preview film width of the runs in pixels
    count: int = bounded(10000, ge=1, le=1_000_000)  # Gaussians of the procedural human
    render_every: int = bounded(2, ge=1, le=100_000)  # render every k-th frame for the previews
    variants: str = ",".join(VARIANTS)  # the ablations to run, comma-separated (e.g. MSDI,prior-only)
    # runs per prompt and variant (seeds 0..K-1); K >= 2 adds the Fréchet distance to real captures
    seeds: int = bounded(1, ge=1, le=1000)
    tables_only: bool = False  # write the tables from the run folders already in out, running nothing
    prompts: str = ""  # the prompts to run, comma-separated numbers of PROMPTS from 0 (empty: all)
    # the corpus whose held-out captures the Fréchet distance compares with (seeds >= 2)
    corpus: str = "data/corpus.npz"

    def __post_init__(self):
        try:
            super().__post_init__()  # (the bounds of every field, this class's too)
        except ValueError as e:
            raise UserError(f"eval --suite: {e}") from None
        unknown = [v for v in self.variants.split(",") if v not in VARIANTS]
        if unknown or not self.variants:
            raise UserError(
                f"eval --suite: --variants {self.variants!r}: expected a comma-separated choice of "
                f"{', '.join(VARIANTS)}"
            )
        checks = [
            (not self.tables_only or os.path.isdir(self.out), f"--out {self.out}: no suite runs to tabulate there"),
            (
                all(p.strip().isdigit() and int(p) < len(PROMPTS) for p in self.prompts.split(","))
                if self.prompts
                else True,
                f"--prompts {self.prompts!r}: expected comma-separated numbers from 0 to {len(PROMPTS) - 1}",
            ),
            (
                self.seeds < 2 or os.path.isfile(self.corpus),
                f"--corpus {self.corpus}: not found; the Fréchet distance of --seeds {self.seeds} compares with its "
                f"held-out captures (build it with `mi-msdi build-corpus --out {self.corpus}`, or --seeds 1)",
            ),
        ]
        for ok, message in checks:
            if not ok:
                raise UserError(f"eval --suite: {message}")

    def numbers(self) -> list[int]:
        """The numbers of the chosen :data:`PROMPTS`, in order (``prompts``; all when empty)."""
        return [int(p) for p in self.prompts.split(",")] if self.prompts else list(range(len(PROMPTS)))

    def chosen(self) -> dict:
        """The :data:`VARIANTS` of ``variants``, in its order."""
        return {v: VARIANTS[v] for v in self.variants.split(",")}

    def base(self, **generate):
        """The :class:`~mi_msdi.pipeline.generate.GenerateOptions` template of every run
        (``generate``: further fields, e.g. the prior)."""
        from ..optimise.msdi import MSDIConfig
        from .generate import GenerateOptions

        return GenerateOptions(
            "",
            res=self.res,
            spp=1,
            count=self.count,
            render_every=self.render_every,
            msdi=MSDIConfig(iterations=self.iterations),
            **generate,
        )


def suite_jobs(out: str, base, prompts=PROMPTS, variants=VARIANTS, seeds: int = 1, numbers=None) -> list:
    """The suite as batch jobs: one per prompt, variant and seed, folder ``out/<prompt #>-<variant>``
    for seed 0 and ``out/<prompt #>-<variant>-s<seed>`` for the others (seed: ``generate --seed``;
    the prompt's number: ``numbers`` [k], default its place in ``prompts``)."""
    from .batch import Job

    jobs = []
    for i, (text, obj) in zip(numbers or range(len(prompts)), prompts):
        for name, change in variants.items():
            for seed in range(seeds):
                change_ = dict(change)
                cfg = replace(base.msdi, seed=seed, **change_.pop("msdi", {}))
                cfg = replace(cfg, weights=cfg.weights.without(*change_.pop("off", [])))
                job_id = f"{i:02d}-{name}" + (f"-s{seed}" if seed else "")
                jobs.append(
                    Job(
                        job_id,
                        replace(
                            base,
                            instruction=text,
                            object=obj,
                            out=os.path.join(out, job_id),
                            msdi=cfg,
                            seed=seed,
                            overwrite=True,
                            progress=False,
                            **change_,
                        ),
                    )
                )
    return jobs


def run_suite(
    out: str,
    base,
    prompts=PROMPTS,
    variants=VARIANTS,
    log=print,
    ray_options: RayOptions | None = None,
    seeds: int = 1,
    corpus: str | None = None,
    tables_only: bool = False,
    numbers=None,
) -> list[dict]:
    """``base``: a GenerateOptions template (iterations, resolution...). The runs go through
    ``mi-msdi batch``'s machinery (:func:`mi_msdi.pipeline.batch.run_batch`: Ray workers, finished
    runs skipped on a rerun); then ``suite.csv``, ``suite.md`` and ``suite.png``. ``seeds`` ≥ 2 and
    ``corpus``: the per-prompt Fréchet distances (:func:`prompt_distances`) in ``suite.md``.
    ``tables_only``: the tables of the runs already in ``out`` (a run without its metrics.json
    counts as failed), nothing run. ``numbers``: the prompts' numbers in the folder names (see
    :func:`suite_jobs`)."""
    jobs = suite_jobs(out, base, prompts, variants, seeds, numbers)
    if tables_only:
        from .batch import read_metrics

        results = [
            {"metrics": m, "status": "done" if m else "failed", "error": "no metrics.json"}
            for m in map(read_metrics, jobs)
        ]
    else:
        results = run_batch(jobs, out, ray_options, log=log, show_progress=base.progress)
    rows = []
    for (job, r), (prompt, variant, seed) in zip(zip(jobs, results), _cells(prompts, variants, seeds)):
        m = r["metrics"]
        if r["status"] == "failed":
            log(f"suite: {prompt!r} {variant} seed {seed} failed: {r['error']}")
        moved = {
            f"moved {p} {k}": m.get("passes", {}).get(p, {}).get(k, float("nan"))
            for p in PASSES
            for k in ("mean_cm", "max_cm")
        }
        planned = {k: m.get("plan", {}).get(k[len("plan ") :], float("nan")) for k in PLAN_KEYS}
        rows.append(
            {
                "prompt": prompt,
                "variant": variant,
                "seed": seed,
                **{k: m.get(k, float("nan")) for k in METRICS + CONTACT},
                **moved,
                **planned,
                "seconds": m.get("seconds", float("nan")),
                "stages": m.get("plan_stages", []),
                "run": job.options.out,
                "ok": r["status"] != "failed",
            }
        )
    distances = None
    if seeds >= 2 and corpus:
        from ..prior.load import load_prior
        from .eval_prior import FeatureSpace

        log(f"suite: Fréchet distances of {seeds} seeds to the held-out captures of {corpus}")
        space = FeatureSpace(load_prior(base.prior, base.text_encoder, base.humanml3d_stats), corpus)
        distances = prompt_distances(space, rows, views={"all": None, "no rotations": space.without_rotations()})
    write_tables(out, rows, distances)
    return rows


def _cells(prompts, variants, seeds):
    """(prompt, variant, seed) of each job of :func:`suite_jobs`, in its order."""
    return [(text, name, seed) for text, _ in prompts for name in variants for seed in range(seeds)]


def _stage_rows(space, run: str, stages: list[dict]) -> dict[str, np.ndarray]:
    """The feature rows of one run's motion, by the activity of each stage's motion prompt (the
    whole motion under the plan's prompt when the plan has one stage)."""
    import torch

    from ..corpus.captures import activity_of
    from ..io import read_json

    X = torch.from_numpy(np.load(os.path.join(run, "motion.npz"))["X"]).float()
    rows = space.of(X[None], [len(X)])
    if not stages:
        plan = read_json(os.path.join(run, "plan.json"), "plan")
        stages = [{"prompt": plan["plan"]["motion_prompt"], "first_frame": 0, "last_frame": len(X) - 1}]
    out: dict[str, list] = {}
    for st in stages:
        act = activity_of([st["prompt"]])
        out.setdefault("walk" if act == "other" else act, []).append(rows[st["first_frame"] : st["last_frame"] + 1])
    return {a: np.concatenate(r) for a, r in out.items()}


def prompt_distances(
    space, rows: list[dict], held_out: int = 32, seed: int = 0, views: dict | None = None
) -> dict[str, dict[tuple[str, str], tuple[float, float]]]:
    """The Fréchet distance of each prompt and variant's motions (every seed's run pooled) to real
    captures: per stage activity (:func:`mi_msdi.corpus.captures.activity_of` of the stage's motion
    prompt), the distance between the per-frame features (:class:`~mi_msdi.pipeline.eval_prior.FeatureSpace`)
    of that activity's frames of all seeds and those of up to ``held_out`` held-out segments of the
    activity; the prompt's distance is their mean weighted by frames. The variants of a prompt are
    compared at the same seed count, so the distance's upward bias at few motions is the same for
    each. ``views`` {name: bool over the features' columns, or None for all of them}: the distance
    of each set of columns (e.g. ``space.without_rotations()``; default {"all": None}), every
    run's features read once. -> {name: {(prompt, variant): (distance, jackknife std over seeds)}}."""
    from ..metrics.motion import frechet_distance

    views = views or {"all": None}
    rng = np.random.default_rng(seed)
    real: dict[str, np.ndarray] = {}

    def reference(act):
        if act not in real:
            held = space.held_out(act)
            if len(held) == 0:
                held = space.held_out("walk")
            real[act] = space.corpus_rows(np.sort(rng.choice(held, min(held_out, len(held)), replace=False)))
        return real[act]

    def distance(runs, columns):
        pooled: dict[str, list] = {}
        for by_act in runs:
            for a, r in by_act.items():
                pooled.setdefault(a, []).append(r)
        pooled = {a: np.concatenate(r) for a, r in pooled.items()}
        n = sum(len(r) for r in pooled.values())
        cut = (lambda f: f) if columns is None else (lambda f: f[:, columns])  # noqa: E731
        return sum(len(r) / n * frechet_distance(cut(r), cut(reference(a))) for a, r in sorted(pooled.items()))

    out: dict[str, dict] = {name: {} for name in views}
    for key in dict.fromkeys((r["prompt"], r["variant"]) for r in rows):
        runs = [
            _stage_rows(space, r["run"], r["stages"])
            for r in rows
            if (r["prompt"], r["variant"]) == key and r.get("ok", True)
        ]
        if len(runs) < 2:
            continue
        for name, columns in views.items():
            fd = distance(runs, columns)
            loo = np.array([distance(runs[:k] + runs[k + 1 :], columns) for k in range(len(runs))])
            spread = np.sqrt((len(runs) - 1) / len(runs) * ((loo - loo.mean()) ** 2).sum())
            out[name][key] = (float(fd), float(spread))
    return out


def write_tables(out: str, rows: list[dict], distances: dict | None = None) -> None:
    """``suite.csv`` (one row per run), ``suite.md`` (means per variant; per prompt, MSDI against
    prior-only, each the mean over its seeds, with ``distances`` where given: {name: the result of
    :func:`prompt_distances`}, one column each, e.g. "all" and "no rotations"), ``suite.json`` and
    ``suite.png`` in ``out``."""
    os.makedirs(out, exist_ok=True)
    buf = io.StringIO()
    w = csv.DictWriter(
        buf, fieldnames=["prompt", "variant", "seed"] + METRICS + CONTACT + MOVED + PLAN_KEYS, extrasaction="ignore"
    )
    w.writeheader()
    w.writerows(rows)
    atomic_write_bytes(os.path.join(out, "suite.csv"), buf.getvalue().encode())
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    mean = {v: {k: _finite_mean([r[k] for r in rows if r["variant"] == v]) for k in METRICS} for v in variants}
    md = ["| variant | " + " | ".join(METRICS) + " |", "|---|" + "---:|" * len(METRICS)]
    md += [f"| {v} | " + " | ".join(f"{mean[v][k]:.4g}" for k in METRICS) + " |" for v in variants]
    seeds = len({r.get("seed", 0) for r in rows})
    fd_note = (
        f"; the Fréchet distance to held-out real captures of the {seeds} seeds' motions (± jackknife std; "
        "better: lower by more than the two stds combined)"
        if distances
        else ""
    )
    md += [
        "",
        f"Per prompt: MSDI against prior-only (the mean over {seeds} seed(s); better = "
        + ", ".join(f"{k} {d} by more than {tol:g}" for k, (d, tol) in COMPARE.items())
        + fd_note
        + "), and the contact targets.",
        "",
        "| prompt | "
        + " | ".join(f"{k} MSDI / prior-only" for k in COMPARE)
        + "".join(f" | Fréchet distance ({name}) MSDI / prior-only" for name in distances or {})
        + " | "
        + " | ".join(CONTACT)
        + " | better on |",
        "|---|" + "---|" * (len(COMPARE) + len(distances or {}) + len(CONTACT) + 1),
    ]
    better_count = prompts_compared = 0
    for prompt in dict.fromkeys(r["prompt"] for r in rows):
        of = {v: [r for r in rows if r["prompt"] == prompt and r["variant"] == v] for v in ("MSDI", "prior-only")}
        if not all(of.values()):
            continue
        by = {v: {k: _finite_mean([r[k] for r in rs]) for k in list(COMPARE) + CONTACT} for v, rs in of.items()}
        cells, wins = [], []
        for k, (d, tol) in COMPARE.items():
            a, b = by["MSDI"][k], by["prior-only"][k]
            gain = (b - a if d == "lower" else a - b) if np.isfinite(a) and np.isfinite(b) else np.nan
            verdict = "better" if gain > tol else ("same" if abs(gain) <= tol else "worse")
            wins += [k] if verdict == "better" else []
            cells.append(f"{a:.3g} / {b:.3g} {verdict}")
        for name, dist in (distances or {}).items():
            a, b = dist.get((prompt, "MSDI")), dist.get((prompt, "prior-only"))
            if a and b:
                tol = float(np.hypot(a[1], b[1]))
                verdict = "better" if b[0] - a[0] > tol else ("worse" if a[0] - b[0] > tol else "same")
                wins += [f"Fréchet distance ({name})"] if verdict == "better" else []
                cells.append(f"{a[0]:.1f} ± {a[1]:.1f} / {b[0]:.1f} ± {b[1]:.1f} {verdict}")
            else:
                cells.append("")
        cells += [f"{by['MSDI'][k]:.3g}" if np.isfinite(by["MSDI"][k]) else "" for k in CONTACT]
        prompts_compared += 1
        better_count += bool(wins)
        md.append(f"| {prompt} | " + " | ".join(cells) + f" | {', '.join(wins)} |")
    if prompts_compared:
        md += [
            "",
            f"MSDI is better than prior-only on at least one of these in {better_count} of {prompts_compared} prompts.",
        ]
    md += [
        "",
        "How far the hand-written passes move the joints in the MSDI runs (seed 0; mean / max over joints and frames, cm;"
        " 0 / 0: the pass left the motion as it was):",
        "",
        "| prompt | " + " | ".join(PASSES) + " |",
        "|---|" + "---:|" * len(PASSES),
    ]
    for r in rows:
        if r["variant"] == "MSDI" and not r.get("seed"):  # (seed 0's run)
            md.append(
                f"| {r['prompt']} | "
                + " | ".join(
                    f"{r.get(f'moved {p} mean_cm', np.nan):.1f} / {r.get(f'moved {p} max_cm', np.nan):.1f}"
                    for p in PASSES
                )
                + " |"
            )
    heads = [f"{k} ({u}) planned / done" if u else f"{k} planned / done" for k, u in PLAN] + DONE
    md += [
        "",
        'Did what the plan asked for happen (the MSDI runs, seed 0; `metrics.json` "plan": '
        "`mi_msdi.metrics.motion.plan_figures`)?",
        "",
        "| prompt | " + " | ".join(heads) + " |",
        "|---|" + "---:|" * len(heads),
    ]

    def num(v):
        return f"{v:.2f}" if np.isfinite(v) else ""

    for r in rows:
        if r["variant"] == "MSDI" and not r.get("seed"):  # (seed 0's run)
            pairs = [f"{num(r.get(a, np.nan))} / {num(r.get(b, np.nan))}" for a, b in PAIRS]
            md.append(
                f"| {r['prompt']} | " + " | ".join(pairs + [num(r.get(f"plan {k}", np.nan)) for k in DONE]) + " |"
            )
    staged = [r for r in rows if r["variant"] == "MSDI" and not r.get("seed") and r.get("stages")]
    if staged:  # plans of stages: did each stage happen, over its own frames?
        md += [
            "",
            'Each stage of a plan of stages (the MSDI runs; `metrics.json` "plan_stages": '
            "`mi_msdi.metrics.evaluate.stage_figures`, over the stage's own frames):",
            "",
            "| prompt | stage | frames | " + " | ".join(heads) + " |",
            "|---|---|---|" + "---:|" * len(heads),
        ]
        for r in staged:
            for st in r["stages"]:
                pairs = [f"{num(st.get(a[5:], np.nan))} / {num(st.get(b[5:], np.nan))}" for a, b in PAIRS]
                md.append(
                    f"| {r['prompt']} | {st.get('prompt', '')} | {st.get('first_frame')}–{st.get('last_frame')} | "
                    + " | ".join(pairs + [num(st.get(k, np.nan)) for k in DONE])
                    + " |"
                )
    atomic_write_bytes(os.path.join(out, "suite.md"), ("\n".join(md) + "\n").encode())
    fds = {name: {f"{p} | {v}": list(d) for (p, v), d in dist.items()} for name, dist in (distances or {}).items()}
    atomic_write_bytes(
        os.path.join(out, "suite.json"), json.dumps({"rows": rows, "mean": mean, "frechet": fds}, indent=1).encode()
    )
    from ..render.images import write_uint8_png

    write_uint8_png(os.path.join(out, "suite.png"), bar_chart(mean, METRICS[:-1]))


def _finite_mean(values) -> float:
    """The mean of the finite values (nan when there are none)."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if len(v) else float("nan")


def bar_chart(mean: dict, metrics: list[str], cols: int = 4) -> np.ndarray:
    """The suite's figure (matplotlib; the paper's Fig. 3 style): one panel per metric with a
    labelled value axis, one bar per variant with its value written on it, the variants in a
    legend. -> (H,W,3) uint8."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    variants = list(mean)
    rows = (len(metrics) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(3.0 * cols, 2.3 * rows), dpi=80, squeeze=False)
    try:
        colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
        for ax, m in zip(axes.flat, metrics):
            vals = np.array([mean[v][m] for v in variants], float)
            bars = ax.bar(range(len(variants)), np.nan_to_num(vals), color=colors[: len(variants)])
            for bar, v in zip(bars, vals):
                ax.annotate(
                    "n/a" if not np.isfinite(v) else f"{v:.3g}",
                    (bar.get_x() + bar.get_width() / 2, bar.get_height()),
                    ha="center",
                    va="bottom",
                    fontsize=7,
                )
            ax.set_title(m, fontsize=8)
            ax.set_xticks([])
            ax.tick_params(labelsize=7)
            ax.margins(y=0.2)
        for ax in list(axes.flat)[len(metrics) :]:
            ax.axis("off")
        fig.legend(bars, variants, loc="lower center", ncol=len(variants), fontsize=8, frameon=False)
        fig.tight_layout(rect=(0, 0.06, 1, 1))
        fig.canvas.draw()
        return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    finally:
        plt.close(fig)
