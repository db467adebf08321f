"""Priors side by side in the whole job: `mi-msdi generate INSTRUCTION --object KIND --prior P` at
defaults on instructions outside the suite; figures of the final motion from the reviewers'
../shared/tools/pose.py (walking frames: pelvis faster than 0.3 m/s), the run's metrics.json and
how far each hand-written pass moved the joints (mean / max cm). Previews are cut to one view of
every 1000th frame (they do not change the motion).

    .venv/bin/python bench/prior_in_generate.py --priors OLD.pt mi_msdi/data/prior.pt [--out out/prior_in_generate]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "..", "shared", "tools"))

from mi_msdi.cli import main as cli  # noqa: E402
from mi_msdi.pipeline.suite import PROMPTS  # noqa: E402

INSTRUCTIONS = [  # none of them is in the suite
    ("a person walks toward the chair and sits on it", "chair"),
    ("walk over to the box and jump onto it", "box"),
    ("walk to the platform, step onto it and turn around", "platform"),
    ("go to the stool and take a seat", "stool"),
    ("turn around", "table"),
]
POSE = [
    ("walk_elbow_flex_median", "walking elbow °"),
    ("walk_arm_raise_p95", "walking upper arm p95 °"),
    ("twist_p95", "twist p95 °"),
    ("pelvis_drop", "pelvis drop m"),
    ("feet_airborne", "lower foot up m"),
]
METRICS = [
    ("hip_yaw_step_max_deg", "hips' largest yaw step °"),
    ("heading_error_p95_deg", "heading error p95 °"),
    ("planted", "planted"),
    ("skating_omnicontrol", "skating"),
    ("object_penetration_max", "object penetration m"),
]


def run(instruction: str, kind: str, out: str, extra: list[str]) -> dict:
    from pose import figures, joints

    with contextlib.redirect_stdout(io.StringIO()):
        rc = cli(
            [
                "generate",
                instruction,
                "--object",
                kind,
                "--out",
                out,
                "--overwrite",
                "--quiet",
                "--render-every",
                "1000",
                "--views",
                "1",
                *extra,
            ]
        )
    assert rc == 0, (instruction, extra, rc)
    with open(os.path.join(out, "metrics.json")) as f:
        m = json.load(f)
    moved = {name: rep["moved_cm"] for name, rep in m.get("stages", {}).items() if "moved_cm" in rep}
    return {**figures(joints(os.path.join(out, "motion.npz"))), **m, "moved": moved}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--priors", nargs="+", required=True, help="checkpoints, one column each")
    ap.add_argument("--out", default="out/prior_in_generate")
    ap.add_argument("--first", type=int, default=0, help="start at this instruction (a run cut short)")
    args = ap.parse_args()
    assert not {i for i, _ in INSTRUCTIONS} & {p for p, _ in PROMPTS}
    print("| instruction | figure | " + " | ".join(os.path.basename(p) for p in args.priors) + " |")
    print("|---|---|" + "---:|" * len(args.priors))
    for i, (instruction, kind) in list(enumerate(INSTRUCTIONS))[args.first :]:
        rows = [
            run(instruction, kind, os.path.join(args.out, f"{i}_{j}"), ["--prior", p])
            for j, p in enumerate(args.priors)
        ]
        for key, label in POSE + METRICS:
            cells = [r.get(key) for r in rows]
            print(f"| {instruction} | {label} | " + " | ".join("–" if v is None else f"{v:.2f}" for v in cells) + " |")
        for name in sorted({n for r in rows for n in r["moved"]}):
            cells = [r["moved"].get(name) for r in rows]
            if all(c is None or c["max_cm"] == 0 for c in cells):
                continue  # a pass that did nothing here
            print(
                f"| {instruction} | {name} moved cm (mean / max) | "
                + " | ".join("–" if c is None else f"{c['mean_cm']:.1f} / {c['max_cm']:.1f}" for c in cells)
                + " |",
                flush=True,
            )


if __name__ == "__main__":
    main()
