"""The prior alone against issue #37's bars: `mi-msdi sample PROMPT --frames 120 --seed S` for each
checkpoint, prompt and seed, measured with the reviewers' ../shared/tools/pose.py. One table,
checkpoints side by side; no timing.

    .venv/bin/python bench/prior_alone.py --priors OLD.pt mi_msdi/data/prior.pt [--seeds 0 1 2]
    .venv/bin/python bench/prior_alone.py --priors mi_msdi/data/prior.pt "mi_msdi/data/prior.pt --guidance-max-t 999"

A column is a checkpoint, optionally followed by `mi-msdi sample` options for it.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import shlex
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "..", "shared", "tools"))

from mi_msdi.cli import main as cli  # noqa: E402

# prompt, the figure and its bar
BARS = [
    ("a person walks forward", "walk_elbow_flex_median", "<=", 35.0),
    ("a person walks forward", "walk_arm_raise_p95", "<=", 45.0),
    ("a person walks forward", "twist_p95", "<=", 20.0),
    ("a person sits down on a chair", "pelvis_drop", ">=", 0.3),
    ("a person sits down on a chair", "knee_flex_end", ">=", 60.0),
    ("a person stands up from a chair", "pelvis_end_rel_start", ">=", 0.3),
    ("a person climbs onto a box", "pelvis_end_rel_start", ">=", 0.25),
    ("a person jumps forward", "feet_airborne", ">=", 0.08),
]


def figures(prior: str, prompt: str, seed: int, cache: dict) -> dict:
    from pose import figures as pose_figures, joints

    key = (prior, prompt, seed)
    if key not in cache:
        with tempfile.TemporaryDirectory() as d:
            out = os.path.join(d, "m.npz")
            path, *extra = shlex.split(prior)
            with contextlib.redirect_stdout(io.StringIO()):
                rc = cli(
                    ["sample", prompt, "--frames", "120", "--seed", str(seed), "--prior", path, "--out", out, *extra]
                )
            assert rc == 0, (prompt, rc)
            cache[key] = pose_figures(joints(out))
    return cache[key]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--priors",
        nargs="+",
        required=True,
        help='checkpoints side by side, each optionally with sample options ("P.pt --guidance 2")',
    )
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = ap.parse_args()
    names = [" ".join([os.path.basename(shlex.split(p)[0]), *shlex.split(p)[1:]]) for p in args.priors]
    print(
        "| prompt | figure (bar) | "
        + " | ".join(f"{n}: seeds {' / '.join(map(str, args.seeds))} (met)" for n in names)
        + " |"
    )
    print("|---|---|" + "---|" * len(names))
    cache: dict = {}
    for prompt, fig, op, bar in BARS:
        cells = []
        for p in args.priors:
            vals = [figures(p, prompt, s, cache)[fig] for s in args.seeds]
            met = sum((v <= bar) if op == "<=" else (v >= bar) for v in vals)
            cells.append(" / ".join(f"{v:.2f}" if abs(v) < 10 else f"{v:.0f}" for v in vals) + f" ({met}/{len(vals)})")
        print(f"| {prompt} | {fig} {op} {bar:g} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
