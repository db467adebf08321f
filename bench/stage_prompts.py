"""Stage prompts against one prompt: `mi-msdi generate INSTRUCTION --object KIND` with and without
`--no-stage-prompts`, side by side, on instructions outside the suite; figures of the final motion
from the reviewers' ../shared/tools/pose.py (walking frames: pelvis faster than 0.3 m/s) and from
the run's metrics.json. Previews are cut to one view of every 1000th frame (they do not change the
motion).

    .venv/bin/python bench/stage_prompts.py [--prior P] [--out out/stage_prompts]
"""

from __future__ import annotations

import argparse
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "..", "shared", "tools"))

from prior_in_generate import INSTRUCTIONS as OUTSIDE, POSE, run  # noqa: E402  (bench/: generate at defaults, figures of its motion)

INSTRUCTIONS = OUTSIDE[:3]  # the sit, the jump and the step-up: none of them is in the suite
METRICS = [
    ("hip_yaw_step_max_deg", "hips' largest yaw step °"),
    ("heading_error_p95_deg", "heading error p95 °"),
    ("planted", "planted"),
    ("object_penetration_max", "object penetration m"),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--prior", default=None, help="checkpoint (default: the shipped one)")
    ap.add_argument("--out", default="out/stage_prompts")
    args = ap.parse_args()
    extra = ["--prior", args.prior] if args.prior else []
    print("| instruction | figure | stage prompts | one prompt |")
    print("|---|---|---:|---:|")
    for i, (instruction, kind) in enumerate(INSTRUCTIONS):
        rows = [
            run(instruction, kind, os.path.join(args.out, f"{i}_{name}"), extra + flags)
            for name, flags in (("stages", []), ("one", ["--no-stage-prompts"]))
        ]
        for key, label in POSE + METRICS:
            cells = [r.get(key) for r in rows]
            print(
                f"| {instruction} | {label} | " + " | ".join("–" if v is None else f"{v:.2f}" for v in cells) + " |",
                flush=True,
            )


if __name__ == "__main__":
    main()
