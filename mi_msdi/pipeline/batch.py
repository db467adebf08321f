"""Many ``generate`` jobs at once on Ray: ``mi-msdi batch JOBS.jsonl --out DIR``.

**Jobs.** Each line of the JSONL file is one job, a JSON object of ``GenerateOptions`` settings:
``{"instruction": "jump onto the box", "object": "box", "seed": 3}``, nested (``{"msdi":
{"iterations": 50}}``) or dotted (``{"msdi.iterations": 50}``), with generate's presets
(:data:`mi_msdi.pipeline.options.PRESETS`: ``"off": ["collision"]`` as ``--no-collision``,
``"seed"`` as ``--seed``, ``msdi.seed`` too unless given),
``"config": "runs/a/config.yaml"`` to start from a run's configuration
(relative to the JOBS file), and ``"id"`` for the folder name (default: the line number,
``0001``...). Job ``ID`` writes ``DIR/ID/`` exactly as ``mi-msdi generate --out DIR/ID`` would:
the same files, the same bytes for the same configuration and seed (with the same number of
torch threads: ``--cpus-per-job``).

**Ray.** Without ``address`` Ray starts on this machine (``ray.init()``), so a laptop needs no
set-up; ``address="auto"`` joins a cluster started with ``ray start --head``, ``ray://HOST:10001``
a remote one. Each worker is an actor with ``cpus_per_job`` CPUs that keeps the read-only models
(prior, text encoder, body, human, judge) loaded between its jobs
(:func:`mi_msdi.pipeline.generate.load_inputs`'s cache). On a cluster every node needs the
package installed and the input files (PLYs, checkpoints) at the same paths; outputs are written
by the workers, so ``DIR`` must be a shared path.

**Resuming.** A job whose folder is a complete run of the same configuration by the same code
(:func:`mi_msdi.io.code_version`: an edited mi_msdi runs it again) is skipped; a failed
job is recorded with its one-line error and the others go on; Ctrl-C stops the workers, keeps
what finished and the summary, and a rerun of the same command continues.

**Summary.** ``DIR/summary.csv`` and ``DIR/summary.md``: per job its status, seconds, error and
metrics, rewritten as jobs finish.
"""

from __future__ import annotations

import csv
import io
import json
import os
import time
from dataclasses import dataclass

from .. import interrupts
from ..config import ConfigError, bounded, check_ranges, with_changes
from ..io import atomic_write_bytes, claim_batch_folder, code_version, read_marker
from .generate import GenerateOptions
from .options import load_config, merge
from ..progress import progress


@dataclass
class RayOptions:
    """Where and how wide a batch runs (``mi-msdi batch``, ``mi-msdi eval --suite``)."""

    address: str | None = None  # a running Ray cluster: auto or ray://HOST:PORT (none: start Ray on this machine)
    # Ray workers (none: as many as the CPUs allow, at most one per job)
    workers: int | None = bounded(None, ge=1, le=100_000)
    cpus_per_job: int = bounded(1, ge=1, le=1024)  # CPUs (and torch threads) of each worker

    def __post_init__(self):
        check_ranges(self)  # every bounded field, a subclass's too


SUMMARY_METRICS = [
    "planted",
    "steps_per_s",
    "skating_omnicontrol",
    "heading_error_deg",
    "object_penetration_max",
    "floor_penetration_max",
    "end_error_3d",
    "frozen_legs",
    "plausibility",
    "feet_above_support",
    "pelvis_surface_above_seat",
]  # the last two where the plan has that contact


@dataclass
class Job:
    id: str
    options: GenerateOptions  # its out is DIR/id


def job_options(spec: dict, where: str, base_dir: str) -> GenerateOptions:
    """One job's GenerateOptions from its JSON object (see the module docstring; the keys and
    presets are generate's: :func:`mi_msdi.pipeline.options.merge`)."""
    spec = dict(spec)
    if "config" in spec:
        path = os.path.join(base_dir, str(spec.pop("config")))
        base = load_config(path, where=f"{where}: {path}")
    elif "instruction" in spec:
        base = GenerateOptions(str(spec["instruction"]))
    else:
        raise ConfigError(f"{where}: give an instruction or a config")
    return merge(base, spec, where, runtime=False)


def read_jobs(path: str, out: str) -> list[Job]:
    """The jobs of a JSONL file, each with ``out = DIR/<id>``; errors name the file and line."""
    try:
        with open(path, encoding="utf-8") as f:
            lines = f.read().splitlines()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the jobs file ({e.strerror or e})") from None
    jobs, seen = [], set()
    base_dir = os.path.dirname(os.path.abspath(path))
    for n, line in enumerate(lines, 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        where = f"{path}:{n}"
        try:
            spec = json.loads(line)
        except ValueError as e:
            raise ConfigError(f"{where}: not a JSON object ({e})") from None
        if not isinstance(spec, dict):
            raise ConfigError(f"{where}: expected a JSON object of generate settings")
        job_id = str(spec.pop("id", f"{n:04d}"))
        if not job_id or "/" in job_id or job_id.startswith(".") or job_id in seen:
            raise ConfigError(f"{where}: id {job_id!r} must be unique, non-empty, without '/' and not start with '.'")
        seen.add(job_id)
        o = job_options(spec, where, base_dir)
        jobs.append(
            Job(job_id, with_changes(o, {"out": os.path.join(out, job_id), "overwrite": True, "progress": False}))
        )
    if not jobs:
        raise ConfigError(f"{path}: no jobs (one JSON object per line)")
    return jobs


def is_done(job: Job) -> bool:
    """Whether the job's folder holds a complete run of this very configuration, by this code."""
    marker = read_marker(job.options.out)
    return bool(
        marker
        and marker.get("status") == "complete"
        and marker.get("code") == code_version()
        and marker.get("config") == json.loads(json.dumps(job.options.config()))
    )


def run_job(o: GenerateOptions, cache: dict) -> dict:
    """One job in a worker: its status, seconds, one-line error and metrics (never raises for a
    job's own failure)."""
    from .generate import generate

    t0 = time.time()
    try:
        metrics = generate(o, log=lambda *_: None, cache=cache)
        return {"status": "done", "seconds": time.time() - t0, "error": "", "metrics": metrics}
    except Exception as e:  # noqa: BLE001  (a job's failure is recorded; KeyboardInterrupt is not an Exception)
        msg = " ".join(str(e).split())
        known = isinstance(e, (ValueError, KeyError, OSError))  # our one-line errors derive from these
        return {
            "status": "failed",
            "seconds": time.time() - t0,
            "metrics": {},
            "error": msg if (known and msg) else f"{type(e).__name__}: {msg}",
        }


class _Worker:
    """A Ray actor: one process with ``threads`` torch threads and its model cache."""

    def __init__(self, threads: int):
        import torch

        import mi_msdi

        mi_msdi.init()  # Dr.Jit, Mitsuba and the plugins

        torch.set_num_threads(threads)
        self.cache: dict = {}

    def run(self, job_id: str, o: GenerateOptions) -> tuple[str, dict]:
        return job_id, run_job(o, self.cache)


def run_batch(
    jobs: list[Job], out: str, ray_options: RayOptions | None = None, log=print, show_progress: bool = True
) -> list[dict]:
    """Run ``jobs`` on Ray (see the module docstring); returns one summary row per job."""
    import ray

    ro = ray_options or RayOptions()
    address, workers, cpus_per_job = ro.address, ro.workers, ro.cpus_per_job

    claim_batch_folder(out, "mi-msdi batch")
    rows = {j.id: _row(j, "pending") for j in jobs}
    todo = []
    for j in jobs:
        if is_done(j):
            rows[j.id] = _row(j, "skipped (done)", read_metrics(j))
        else:
            todo.append(j)
    write_summary(out, jobs, rows)
    if not todo:
        log(f"batch: all {len(jobs)} jobs are done already ({out}/summary.md)")
        return [rows[j.id] for j in jobs]
    started_here = not ray.is_initialized()
    if started_here:
        kw = {"address": address} if address else {"num_cpus": os.cpu_count()}
        ray.init(include_dashboard=False, logging_level="ERROR", log_to_driver=False, **kw)
    try:
        free = int(ray.cluster_resources().get("CPU", 1))
        n = max(1, min(workers or free // cpus_per_job, len(todo)))
        actor = ray.remote(num_cpus=cpus_per_job)(_Worker)
        pool = ray.util.ActorPool([actor.remote(cpus_per_job) for _ in range(n)])
        log(
            f"batch: {len(todo)} of {len(jobs)} jobs on {n} Ray worker(s) x {cpus_per_job} CPU "
            f"({len(jobs) - len(todo)} done already)"
        )
        by_id = {j.id: j for j in todo}
        for j in todo:
            pool.submit(lambda a, job: a.run.remote(job.id, job.options), j)
        # Ctrl-C / SIGTERM set a flag that is checked between short waits: a signal that lands
        # inside Ray's own wait could otherwise be lost and the batch would run on to the end
        with interrupts.deferred() as flag, progress(len(todo), "batch", "job", enabled=show_progress) as bar:
            while pool.has_next():
                if flag.pending():
                    raise KeyboardInterrupt(flag.pending())
                try:
                    job_id, result = pool.get_next_unordered(timeout=0.25)
                except TimeoutError:
                    continue
                rows[job_id] = _row(
                    by_id[job_id], result["status"], result["metrics"], result["seconds"], result["error"]
                )
                write_summary(out, jobs, rows)
                bar.update()
                if result["status"] == "failed":
                    log(f"batch: job {job_id} failed: {result['error']}")
    finally:  # Ctrl-C included: the workers stop, the summary keeps what finished
        write_summary(out, jobs, rows)
        if started_here:
            ray.shutdown()
    failed = sum(r["status"] == "failed" for r in rows.values())
    log(f"batch: {len(jobs) - failed} of {len(jobs)} jobs done, {failed} failed -> {out}/summary.md")
    return [rows[j.id] for j in jobs]


def read_metrics(job: Job) -> dict:
    """A job folder's metrics.json ({} where there is none)."""
    try:
        with open(os.path.join(job.options.out, "metrics.json")) as f:
            return json.load(f)
    except (OSError, ValueError):
        return {}


def _row(job: Job, status: str, metrics: dict | None = None, seconds: float | None = None, error: str = "") -> dict:
    m = metrics or {}
    return {
        "id": job.id,
        "status": status,
        "seconds": seconds if seconds is not None else m.get("seconds", ""),
        "error": error,
        "instruction": job.options.instruction,
        "object": job.options.object or "",
        "seed": job.options.seed,
        **{k: m.get(k, "") for k in SUMMARY_METRICS},
        "metrics": m,
    }


def write_summary(out: str, jobs: list[Job], rows: dict) -> None:
    """summary.csv and summary.md, in the jobs' order."""
    cols = ["id", "status", "seconds", "error", "instruction", "object", "seed"] + SUMMARY_METRICS
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore")
    w.writeheader()
    for j in jobs:
        w.writerow(rows[j.id])
    atomic_write_bytes(os.path.join(out, "summary.csv"), buf.getvalue().encode())

    def cell(v):
        return f"{v:.3g}" if isinstance(v, float) else str(v).replace("|", "/")

    done = sum(rows[j.id]["status"] in ("done", "skipped (done)") for j in jobs)
    failed = sum(rows[j.id]["status"] == "failed" for j in jobs)
    md = [
        f"# Batch: {done} of {len(jobs)} jobs done, {failed} failed",
        "",
        "| " + " | ".join(cols) + " |",
        "|" + "---|" * len(cols),
    ]
    md += ["| " + " | ".join(cell(rows[j.id][c]) for c in cols) + " |" for j in jobs]
    atomic_write_bytes(os.path.join(out, "summary.md"), ("\n".join(md) + "\n").encode())
