"""`mi-msdi batch` against running the same jobs one after the other with `mi-msdi generate`.

    python bench/batch.py [--jobs 8] [--workers 2] [--iterations 20]

Both sides run the same small jobs (four instructions x seeds); the sequential side is one
`mi-msdi generate` process per job (each loads the prior and the assets again), the batch side one
`mi-msdi batch` process with ``--workers`` local Ray workers of one CPU each (each loads them
once). Prints both wall times and their ratio, and checks that every job's motion is the same.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CLI = os.path.join(os.path.dirname(sys.executable), "mi-msdi")
TEXTS = ["walk to the table", "walk to the chair", "walk around the table", "walk away from the box"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=8)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--iterations", type=int, default=20)
    args = ap.parse_args(argv)
    small = {"res": 32, "spp": 1, "count": 3000, "render_every": 20, "msdi.iterations": args.iterations}
    flags = [
        "--res",
        "32",
        "--spp",
        "1",
        "--count",
        "3000",
        "--render-every",
        "20",
        "--iterations",
        str(args.iterations),
        "--quiet",
    ]
    jobs = [
        {"id": f"job{i}", "instruction": TEXTS[i % len(TEXTS)], "seed": i // len(TEXTS), **small}
        for i in range(args.jobs)
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}  # one torch thread, as each batch worker has
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        for j in jobs:
            subprocess.run(
                [
                    CLI,
                    "generate",
                    j["instruction"],
                    "--seed",
                    str(j["seed"]),
                    "--out",
                    os.path.join(tmp, "seq", j["id"]),
                ]
                + flags,
                check=True,
                env=env,
                capture_output=True,
            )
        seq = time.perf_counter() - t0
        path = os.path.join(tmp, "jobs.jsonl")
        with open(path, "w") as f:
            f.write("\n".join(json.dumps(j) for j in jobs) + "\n")
        t0 = time.perf_counter()
        subprocess.run(
            [CLI, "batch", path, "--out", os.path.join(tmp, "batch"), "--workers", str(args.workers), "--quiet"],
            check=True,
            capture_output=True,
        )
        par = time.perf_counter() - t0
        same = all(
            np.array_equal(
                np.load(os.path.join(tmp, "seq", j["id"], "motion.npz"))["X"],
                np.load(os.path.join(tmp, "batch", j["id"], "motion.npz"))["X"],
            )
            for j in jobs
        )
    print("| jobs | workers | sequential generate (s) | batch (s) | batch / sequential | same motions |")
    print("|---:|---:|---:|---:|---:|---|")
    print(f"| {args.jobs} | {args.workers} | {seq:.1f} | {par:.1f} | {par / seq:.2f} | {same} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
