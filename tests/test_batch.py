"""mi-msdi batch: jobs on a local Ray, results identical to generate, errors recorded, resumable."""

import csv
import json
import os

import numpy as np
import pytest

ray = pytest.importorskip("ray")

TINY = {"res": 16, "spp": 1, "count": 300, "render_every": 1000, "sample_steps": 5, "msdi.iterations": 2}


def _jobs(path, specs):
    with open(path, "w") as f:
        for s in specs:
            f.write(json.dumps(s) + "\n")
    return str(path)


@pytest.mark.e2e
def test_batch_on_two_local_workers(tmp_path, capsys):
    import torch

    from mi_msdi.cli import main
    from mi_msdi.config import with_changes
    from mi_msdi.pipeline.generate import generate
    from mi_msdi.pipeline.batch import read_jobs

    jobs = _jobs(
        tmp_path / "jobs.jsonl",
        [
            {"id": "walk", "instruction": "walk to the table", **TINY},
            {"instruction": "walk to the chair", "seed": 3, "off": ["collision"], **TINY},
            {"id": "bad", "instruction": "walk to the table", "object": "spaceship", **TINY},
        ],
    )
    out = str(tmp_path / "out")
    assert main(["batch", jobs, "--out", out, "--workers", "2", "--quiet"]) == 1  # one job failed
    rows = {r["id"]: r for r in csv.DictReader(open(os.path.join(out, "summary.csv")))}
    assert [rows[k]["status"] for k in ("walk", "0002", "bad")] == ["done", "done", "failed"]
    assert "spaceship" in rows["bad"]["error"] and "\n" not in rows["bad"]["error"]
    assert float(rows["walk"]["planted"]) >= 0 and "| walk | done |" in open(os.path.join(out, "summary.md")).read()
    # each result is what generate writes for the same configuration (with the worker's 1 thread)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for job in read_jobs(jobs, out)[:2]:
            single = str(tmp_path / f"single_{job.id}")
            generate(with_changes(job.options, {"out": single}), log=lambda *_: None)
            a, b = np.load(os.path.join(out, job.id, "motion.npz")), np.load(os.path.join(single, "motion.npz"))
            assert all(np.array_equal(a[k], b[k]) for k in a.files), job.id
            assert (
                open(os.path.join(out, job.id, "config.yaml")).read()
                == open(os.path.join(single, "config.yaml")).read()
            )
    finally:
        torch.set_num_threads(threads)
    # a rerun skips the finished jobs (and tries the failed one again)
    stamp = os.path.getmtime(os.path.join(out, "walk", "motion.npz"))
    capsys.readouterr()
    assert main(["batch", jobs, "--out", out, "--workers", "2", "--quiet"]) == 1
    rows = {r["id"]: r for r in csv.DictReader(open(os.path.join(out, "summary.csv")))}
    assert rows["walk"]["status"] == rows["0002"]["status"] == "skipped (done)" and rows["bad"]["status"] == "failed"
    assert os.path.getmtime(os.path.join(out, "walk", "motion.npz")) == stamp


@pytest.mark.parametrize(
    "line,message",
    [
        ("{not json", "not a JSON object"),
        ('{"seed": 1}', "give an instruction or a config"),
        ('{"instruction": "walk", "msdi": {"itterations": 2}}', "msdi.itterations: unknown setting"),
        ('{"instruction": "walk", "res": "big"}', "res: expected an integer"),
        ('{"instruction": "walk", "out": "x"}', "set by the batch"),
        ('{"instruction": "walk", "off": ["wings"]}', "no loss term 'wings'"),
    ],
)
def test_bad_jobs_files_fail_in_one_line_before_ray_starts(tmp_path, capsys, line, message):
    from mi_msdi.cli import main

    path = tmp_path / "jobs.jsonl"
    path.write_text('{"instruction": "walk to the table"}\n' + line + "\n")
    assert main(["batch", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and "jobs.jsonl:2" in err[0]
    assert not ray.is_initialized()


@pytest.mark.e2e
def test_ctrl_c_stops_the_batch_and_a_rerun_continues(tmp_path):
    """SIGINT while jobs run: exit 130 with a one-line hint, the finished jobs and the summary
    stay; the same command again runs only what is left."""
    import signal
    import subprocess
    import sys
    import time

    cli = os.path.join(os.path.dirname(sys.executable), "mi-msdi")
    slow = {**TINY, "msdi.iterations": 30, "sample_steps": 20}
    jobs = _jobs(
        tmp_path / "jobs.jsonl",
        [{"id": f"j{i}", "instruction": "walk to the table", "seed": i, **slow} for i in range(4)],
    )
    out = str(tmp_path / "out")
    summary = os.path.join(out, "summary.csv")

    def statuses():
        try:
            return {r["id"]: r["status"] for r in csv.DictReader(open(summary))}
        except OSError:
            return {}

    p = subprocess.Popen(
        [cli, "batch", jobs, "--out", out, "--workers", "1", "--quiet"], stderr=subprocess.PIPE, text=True
    )
    deadline = time.time() + 240
    while "done" not in statuses().values() and time.time() < deadline and p.poll() is None:
        time.sleep(0.2)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "rerun the same command to continue" in err.strip().splitlines()[-1]
    first = statuses()
    done = [k for k, v in first.items() if v == "done"]
    assert done and len(done) < 4, first
    stamp = os.path.getmtime(os.path.join(out, done[0], "motion.npz"))
    r = subprocess.run(
        [cli, "batch", jobs, "--out", out, "--workers", "1", "--quiet"], capture_output=True, text=True, timeout=400
    )
    assert r.returncode == 0, r.stderr
    second = statuses()
    assert all(second[k] == "skipped (done)" for k in done) and set(second.values()) <= {"done", "skipped (done)"}
    assert os.path.getmtime(os.path.join(out, done[0], "motion.npz")) == stamp
