"""What the built-in planner makes of instructions outside the suite (issue #38's fifteen and more):
per instruction, the plan (gait, speed, facing, turn, stand-up, motion prompt) and what it
understood, or the one-line refusal naming the part it would leave out. One table; no timing.

    .venv/bin/python bench/planner_audit.py
"""

from __future__ import annotations

import os
import re
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mi_msdi.assets.objects import procedural_object  # noqa: E402
from mi_msdi.planning.builtin import named_object  # noqa: E402
from mi_msdi.planning.llm import make_plan  # noqa: E402
from mi_msdi.planning.plan import ObjectInfo, PlanError, SceneDescription  # noqa: E402
from mi_msdi.planning.refine import refine  # noqa: E402

INSTRUCTIONS = [
    "walk slowly around the table",
    "walk quickly to the box",
    "walk happily to the table",
    "walk to the chair like an old person and sit down",
    "walk to the chair, sit down, then stand up",
    "walk in a zig-zag toward the box",
    "walk to the box and jump over it",
    "walk backwards toward the chair and sit down",
    "step onto the platform and turn around",
    "turn left by 45 degrees",
    "turn right by 90 degrees",
    "sneak up to the table",
    "walk casually to the sofa",
    "walk to the table and turn around",
    "run past the sofa",
    "walk to the table, then wave",
    "walk between the table and the wall",
    "walk along the sofa",
    "a person stands up",
    "walk to the table and back",
    "walk back to the table",
    "walk to the box and walk away from it",
    "jog to the table",
    "walk in a curve to the box",
    "walk sideways to the table",
    "step off the box",
    "jump off the box",
    "lie on the sofa",
    "turn right by 30 degrees",
]
KINDS = ("table", "chair", "box", "sofa", "stool", "step", "platform")


def main() -> None:
    print("| instruction | plan | understood | refused (exit 2) |\n|---|---|---|---|")
    for text in INSTRUCTIONS:
        ref = re.search(rf"\b(?:the|a|an)\s+(?:\w+\s+)?({'|'.join(KINDS)})\b", text)  # the object referred to
        kind = ref.group(1) if ref else named_object(text, KINDS) or "table"
        obj = procedural_object(kind, position=(0.5, 0.0, 3.0))
        scene = SceneDescription(text, objects=[ObjectInfo.from_object(obj)])
        try:
            p = make_plan(scene)
            t = refine(p, scene)
        except PlanError as e:
            reason = str(e).split("cannot carry it out: ")[-1].split("; rephrase")[0]
            print(f"| {text} | – | – | {reason} |")
            continue
        what = (
            f"{p.gait}, {t.frames} frames"
            + (f", {p.speed:g} m/s" if p.speed else "")
            + (", backwards" if p.facing == "backward" else "")
            + (f", turn {p.turn_deg:+g}°" if p.turn_deg else "")
            + (", stands up" if p.stand_up else "")
            + f": “{p.motion_prompt}”"
        )
        print(f"| {text} | {what} | {', '.join(p.understood) or '–'} | – |")


if __name__ == "__main__":
    main()
