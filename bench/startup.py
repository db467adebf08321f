"""Start-up time of the command line: ``mi-msdi --help``, ``plan --help`` and ``generate --help``
(the parser only, no work), median of a few runs each in a fresh interpreter, for this checkout and
optionally another (a worktree of an older commit), side by side in one process.

    .venv/bin/python bench/startup.py [--base /tmp/wt-old] [--runs 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

COMMANDS = (["--help"], ["plan", "--help"], ["generate", "--help"])


def timed(root: str, argv: list[str], runs: int) -> float:
    env = {**os.environ, "PYTHONPATH": root}
    code = "import sys, mi_msdi.cli as c; assert c.__file__.startswith(sys.argv[1]); sys.exit(c.main(sys.argv[2:]))"
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        r = subprocess.run(
            [sys.executable, "-c", code, os.path.realpath(root), *argv],
            env=env,
            cwd=root,
            capture_output=True,
            text=True,
            timeout=300,
        )
        if r.returncode != 0:
            raise SystemExit(f"{root}: mi-msdi {' '.join(argv)} failed: {r.stderr.strip()[-300:]}")
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", default=None, help="another checkout to compare with (default: none)")
    ap.add_argument("--runs", type=int, default=5, help="runs per command (default: 5)")
    a = ap.parse_args(argv)
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    roots = [("this checkout", here)] + ([("base", a.base)] if a.base else [])
    print("| command | " + " | ".join(f"{n} (s)" for n, _ in roots) + (" | ratio |" if a.base else " |"))
    print("|---|" + "---:|" * (len(roots) + bool(a.base)))
    for cmd in COMMANDS:
        t = [timed(root, cmd, a.runs) for _, root in roots]
        ratio = f" | {t[1] / t[0]:.1f}x faster |" if a.base else " |"
        print(f"| mi-msdi {' '.join(cmd)} | " + " | ".join(f"{x:.2f}" for x in t) + ratio)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
