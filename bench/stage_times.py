"""Where a run's time goes: the seconds of every stage of ``mi-msdi generate`` (metrics.json's
``stages``), for one or more instructions, side by side in one process.

    .venv/bin/python bench/stage_times.py [--out DIR] [--render-every K] [INSTRUCTION ...] [-- GENERATE FLAGS]

Default instructions: ``make demo``'s and "a person walks toward the chair and sits on it"; each
is run with ``--render-every`` 2 and 1 respectively unless given. Prints a markdown table, one
row per stage, one column per run, with each stage's share of the run's wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

DEFAULT = [
    ("walk four meters toward a table two meters away", 2),
    ("a person walks toward the chair and sits on it", 1),
]


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = argv[argv.index("--") + 1 :] if "--" in argv else []
    argv = argv[: argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("instructions", nargs="*")
    ap.add_argument("--out", default="out/stage_times")
    ap.add_argument(
        "--render-every",
        type=int,
        default=None,
        help="for every instruction (default: 2 for the demo's, 1 for the sit)",
    )
    a = ap.parse_args(argv)
    from mi_msdi.cli import main as cli

    runs = (
        [(t, a.render_every or 1) for t in a.instructions]
        if a.instructions
        else [(t, a.render_every or k) for t, k in DEFAULT]
    )
    columns = []
    for i, (text, every) in enumerate(runs):
        out = os.path.join(a.out, f"{i:02d}")
        rc = cli(["generate", text, "--out", out, "--overwrite", "--quiet", "--render-every", str(every), *extra])
        if rc != 0:
            print(f"stage_times: generate failed for {text!r} (exit {rc})", file=sys.stderr)
            return rc
        m = json.load(open(os.path.join(out, "metrics.json")))
        columns.append((f"{text} (every {every})", m["stages"], m["seconds"]))
    names = list(dict.fromkeys(n for _, st, _ in columns for n in st))
    print("| stage | " + " | ".join(c for c, _, _ in columns) + " |")
    print("|---|" + "---:|" * len(columns))
    for n in names:
        cells = [
            f"{st[n]['seconds']:.1f} s ({st[n]['seconds'] / total:.0%})" if n in st else "–" for _, st, total in columns
        ]
        print(f"| {n} | " + " | ".join(cells) + " |")
    print("| whole run (from the job's start) | " + " | ".join(f"{t:.1f} s" for _, _, t in columns) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
