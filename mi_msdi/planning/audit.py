"""What a plan carries out of its instruction, and what it leaves out.

A planner (built-in or LLM) returns one :class:`~mi_msdi.planning.plan.Plan`; :func:`audit` reads
the instruction against it with one rule table, :data:`ASPECTS`: each rule finds a part of an
instruction (an action, a manner or speed, a facing, a path shape, a turn) and says how a plan shows
that it carries it out. A part the plan does not carry out is *dropped*, and
:func:`~mi_msdi.planning.llm.make_plan` refuses such a plan unless asked for a best effort, so an
instruction is never silently reduced ("walk slowly to the chair" is not a brisk walk that says
nothing). Adding a phrase is adding a rule.

>>> from mi_msdi.planning.plan import Plan, Waypoint
>>> p = Plan([Waypoint(0, 0, 0), Waypoint(1, 0, 3)], "a person walks forward")
>>> audit("walk slowly forward, then sit down", p).dropped
["'slowly' (manner: the plan keeps the gait's pace)", "'sit' (action: the plan has no sit)"]
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .plan import Plan
from .refine import GAITS

SLOW, FAST = 0.8, 1.2  # a plan whose speed is below 0.8 times its gait's cruise goes slowly, above 1.2 times quickly


def _pace(p: Plan) -> float:
    """The plan's speed as a share of its gait's cruise speed (1: the gait's own)."""
    return 1.0 if p.speed is None else p.speed / GAITS.get(p.gait, GAITS["walk"])[0]


def _said(*words: str) -> Callable[[Plan], bool]:
    """Carried when the motion prompt asks the prior for one of ``words``."""
    pat = re.compile(r"\b(" + "|".join(words) + r")")
    return lambda p: bool(pat.search(p.motion_prompt.lower()))


def side_changes(p: Plan) -> int:
    """How often the plan's waypoints cross from one side of the line from its first to its last
    waypoint to the other (a zig-zag: at least 2)."""
    pts = [(w.x, w.z) for w in p.waypoints]
    if len(pts) < 3:
        return 0
    (x0, z0), (x1, z1) = pts[0], pts[-1]
    sides = [s for s in ((x1 - x0) * (z - z0) - (z1 - z0) * (x - x0) for x, z in pts[1:-1]) if abs(s) > 1e-6]
    return sum((a > 0) != (b > 0) for a, b in zip(sides, sides[1:]))


ALONG = r"\balong\b(?!\s+(a|an|the|this|that)\s+([\w-]+\s+)?(path|route|line|way|track|course)\b)"


def bulge(p: Plan) -> float:
    """How far the plan's waypoints bow out from the line from its first to its last waypoint, as
    a share of that line's length (a straight walk: 0; a curve: 0.25)."""
    pts = np.array([(w.x, w.z) for w in p.waypoints], float)
    d = pts[-1] - pts[0]
    length = float(np.linalg.norm(d))
    if len(pts) < 3 or length < 1e-6:
        return 0.0
    off = (d[0] * (pts[:, 1] - pts[0, 1]) - d[1] * (pts[:, 0] - pts[0, 0])) / length
    return float(np.abs(off).max() / length)


# "... and walk back", "... and come back", "... and back", "there and back", "... and return": the
# path ends where it started ("walk back to the chair" is a walk to the chair, not a return)
RETURN = (
    r"\b(returns?|returning|there and back|and back|(walks?|comes?|goes?|runs?|jogs?|heads?|walking|running)"
    r"\s+back)\b(?!\s+(to|toward|towards|into|onto)\b)"
)


def returns(p: Plan, near: float = 0.5, out: float = 1.0) -> bool:
    """Whether the plan comes back: its last waypoint within ``near`` m of its first, after going
    at least ``out`` m away from it."""
    (x0, z0), (x1, z1) = (p.waypoints[0].x, p.waypoints[0].z), (p.waypoints[-1].x, p.waypoints[-1].z)
    far = max(((w.x - x0) ** 2 + (w.z - z0) ** 2) ** 0.5 for w in p.waypoints)
    return ((x1 - x0) ** 2 + (z1 - z0) ** 2) ** 0.5 <= near and far >= out


TIMES = {"twice": 2, "two times": 2, "thrice": 3, "three times": 3, "four times": 4}
# ("once": the default, and a conjunction too)
REPEAT = r"\b(twice|thrice|two times|three times|four times|(\d+) times)\b"


def times_of(m: re.Match) -> int:
    """How many times a :data:`REPEAT` match asks for ("twice": 2, "5 times": 5)."""
    return int(m.group(2)) if m.group(2) else TIMES[m.group(1)]


def loops(p: Plan) -> float:
    """How many times the plan's waypoints wind around: the polyline's net turn over 360 degrees
    (a loop around an object: about 1)."""
    pts = [(w.x, w.z) for w in p.waypoints]
    legs = [(b[0] - a[0], b[1] - a[1]) for a, b in zip(pts, pts[1:]) if abs(b[0] - a[0]) + abs(b[1] - a[1]) > 1e-9]
    turn = sum(math.atan2(u[0] * v[1] - u[1] * v[0], u[0] * v[0] + u[1] * v[1]) for u, v in zip(legs, legs[1:]))
    return abs(turn) / (2 * math.pi)


def _repeated(m: re.Match, p: Plan) -> bool:
    # the loops asked for, each a full turn (the first and last legs' corners short of one)
    return loops(p) >= times_of(m) - 0.5


def _turn_by(m: re.Match, p: Plan) -> bool:
    want = float(m.group(1))
    return abs(abs(p.turn_deg) - want) <= 5.0


@dataclass(frozen=True)
class Aspect:
    """One rule: ``pattern`` finds the part in the instruction (lower case); ``carried(plan)`` (or
    ``carried_match(match, plan)``) says whether the plan carries it out; ``kind`` and ``why`` name
    it in the report."""

    kind: str  # action | manner | gait | facing | path | repeat | sequence | turn
    pattern: str
    carried: Callable[[Plan], bool] | None = None
    why: str = ""
    carried_match: Callable[[re.Match, Plan], bool] | None = None

    def check(self, m: re.Match, plan: Plan) -> bool:
        return self.carried_match(m, plan) if self.carried_match is not None else self.carried(plan)


# Manners the prior has learnt (the Bandai-Namco styles' captions, "a person walks forward happily"):
# the instruction's word -> the phrase a motion prompt carries.
MANNERS: dict[str, str] = {
    r"happily|happy|cheerfully|joyfully": "happily",
    r"sadly|sad|gloomily": "sadly",
    r"angrily|angry|furiously": "angrily",
    r"proudly|proud": "proudly",
    r"wearily|tiredly|tired|exhausted": "wearily",
    r"energetically|energetic|actively|vigorously": "energetically",
    r"timidly|shyly|nervously|unconfidently": "timidly",
    r"like an old (person|man|woman)|elderly": "like an old person",
    r"like a child|childishly": "like a child",
    r"with a swagger|swaggering|swaggers": "with a swagger",
    r"heavily|with heavy steps|stomping|stomps": "with heavy steps",
    r"theatrically|dramatically": "theatrically",
    r"youthfully": "youthfully",
}
SLOW_WORDS = r"slowly|slow|leisurely|unhurriedly"
FAST_WORDS = r"quickly|fast|briskly|hurriedly|in a hurry|rapidly"
PACES = {"slowly": 0.7, "quickly": 1.7}  # m/s of a walk asked to go slowly / quickly (a walk cruises at 1.2)


def manner_of(text: str) -> tuple[str | None, list[str]]:
    """The pace ("slowly", "quickly" or None) and the learnt manner phrases an instruction asks for."""
    pace = (
        "slowly"
        if re.search(rf"\b({SLOW_WORDS})\b", text)
        else "quickly"
        if re.search(rf"\b({FAST_WORDS})\b", text)
        else None
    )
    return pace, [phrase for words, phrase in MANNERS.items() if re.search(rf"\b({words})\b", text)]


ASPECTS: tuple[Aspect, ...] = (
    # manners and speeds
    Aspect("manner", rf"\b({SLOW_WORDS})\b", lambda p: _pace(p) < SLOW, "the plan keeps the gait's pace"),
    Aspect(
        "manner",
        rf"\b({FAST_WORDS})\b",
        lambda p: _pace(p) > FAST or p.gait == "run",  # "walk quickly" as a run is quick too
        "the plan keeps the gait's pace",
    ),
    *(
        Aspect("manner", rf"\b({words})\b", _said(phrase), "the motion prompt does not ask for it")
        for words, phrase in MANNERS.items()
    ),
    Aspect(
        "manner",
        r"\b(casually|calmly|relaxed|confidently|cautiously|carefully|gracefully|lazily|quietly|"
        r"sneak|sneaks|sneaking|tiptoe|tiptoes|tiptoeing|creep|creeps|creeping|limp|limps|limping|"
        r"stagger|staggers|march|marches|marching|skip|skips|skipping|crawl|crawls|crawling)\b",
        lambda p: False,
        "the prior has not learnt this manner",
    ),
    Aspect(
        "gait",
        r"\b(run|runs|running|jog|jogs|jogging|sprint|sprints|sprinting)\b",
        lambda p: p.gait == "run",
        "the plan walks",
    ),
    # facing
    Aspect("facing", r"\bbackwards?\b", lambda p: p.facing == "backward", "the plan faces along its path"),
    Aspect(
        "facing", r"\b(sideways|side-?steps?|side-?stepping|facing)\b", lambda p: False, "the plan faces along its path"
    ),
    # path shapes
    Aspect("path", r"\bzig-?zag(s|ging)?\b", lambda p: side_changes(p) >= 2, "the plan has no zig-zag"),
    Aspect(
        "path",
        r"\b(curve|curves|curving|curved|arc|arcs|arcing)\b",
        lambda p: bulge(p) >= 0.15 and side_changes(p) == 0,
        "the plan has no curve of its own",
    ),
    Aspect(
        "path",
        r"\b(winding|winds|weave|weaves|weaving|meander|meanders|meandering|s-shaped|snaking|snakes)\b",
        lambda p: side_changes(p) >= 2,
        "the plan does not wind from side to side",
    ),
    Aspect("path", r"\bbetween\b", lambda p: False, "the plan does not pass between objects"),
    Aspect(  # ("along a winding path": the path's shape, not an object to follow)
        "path",
        ALONG,
        lambda p: p.contact_kind("walk_along"),
        "the plan does not follow an object",
    ),
    Aspect("path", RETURN, returns, "the plan does not come back"),
    # a second leg of a sequence ("walk to the box and then walk away from it"): a path of one leg leaves it out
    Aspect(
        "sequence",
        r"(\band\b|\bthen\b|\bafter that\b|,)\s+(then\s+)?(walks?|runs?|goes|go|heads?|jogs?|moves?)"
        r"\s+(on\s+)?(to|toward|towards|away from|past|around|up to|over to)\b",
        lambda p: len(p.waypoints) >= 3,
        "the plan has one leg",
    ),
    Aspect(
        "path",
        r"\b(in|into) a (circle|loop|square|figure)\b|\bfigure[- ]eight\b",
        lambda p: len(p.waypoints) >= 6,
        "the plan has no loop",
    ),
    Aspect("repeat", REPEAT, why="the plan does it once", carried_match=_repeated),  # "around the table twice"
    # turns
    Aspect("turn", r"\bturn(s|ing)?\b", lambda p: abs(p.turn_deg) > 1.0 or _said("turn")(p), "the plan does not turn"),
    Aspect(
        "turn", r"\b(\d+(?:\.\d+)?)\s*(?:degrees?|deg|°)", why="the plan turns by another angle", carried_match=_turn_by
    ),
    # actions
    Aspect(
        "action", r"\bsit(s|ting)?\b|\btakes?\s+a\s+seat\b|\bsat\b", lambda p: p.gait == "sit", "the plan has no sit"
    ),
    Aspect(
        "action",
        r"\b(stand|stands|standing|get|gets|getting|got)\s+(back\s+)?up\b|\brises?\b|\brising\b",
        lambda p: p.gait == "stand" or p.stand_up or _said("stands up", "gets up", "rises")(p),
        "the plan has no stand-up",
    ),
    Aspect(
        "action",
        r"\bjump(s|ing|ed)?\b|\bleaps?\b|\bleaping\b|\bhops?\b|\bhopping\b",
        lambda p: p.gait == "jump" or _said("jump", "leap", "hop")(p),
        "the plan has no jump",
    ),
    Aspect(
        "action",
        r"\b(jump(s|ing|ed)?|leaps?|hops?|steps?|climbs?)\s+over\b",
        lambda p: p.contact_kind("jump_over"),
        "the plan does not cross the object",
    ),
    Aspect(
        "action",
        r"\bclimb(s|ing|ed)?\b|\bsteps?\s+(up\s+)?(onto|on to|on top of|up)\b|\bstepping\s+(up|onto)\b",
        lambda p: p.gait == "step" or _said("climb", "steps up")(p),
        "the plan has no step up",
    ),
    Aspect(
        "action",
        r"\b(climb(s|ing)?|step(s|ping)?|jump(s|ing)?|get(s|ting)?|hop(s|ping)?|leap(s|ing)?)\s+(back\s+)?"
        r"(down|off)\b",
        lambda p: (
            p.contact_kind("start_on_top")
            or _said("down from", "steps down", "climbs down", "jumps down", "jumps off", "gets down")(p)
        ),
        "the plan does not come down",
    ),
    Aspect("action", r"\b(lie|lies|lying|lay|lays)\b", _said("lie", "lies", "lying"), "the plan does not lie down"),
    Aspect("action", r"\b(wave|waves|waving)\b", _said("wave"), "the plan does not wave"),
    Aspect("action", r"\b(dance|dances|dancing)\b", _said("dance"), "the plan does not dance"),
    Aspect("action", r"\b(kick|kicks|kicking)\b", _said("kick"), "the plan does not kick"),
    Aspect("action", r"\b(punch|punches|punching)\b", _said("punch"), "the plan does not punch"),
    Aspect(
        "action",
        r"\b(crouch|crouches|crouching|squat|squats|squatting)\b",
        _said("crouch", "squat"),
        "the plan does not crouch",
    ),
    Aspect(
        "action",
        r"\b(backflips?|cartwheels?|spins?|spinning)\b",
        _said("backflip", "cartwheel", "spin"),
        "the plan does not do it",
    ),
    Aspect(
        "action",
        r"\b(pick|picks|picking|grab|grabs|lift|lifts|carry|carries|carrying|push|pushes|pull|pulls|"
        r"open|opens|throw|throws|kneel|kneels|kneeling|bow|bows|clap|claps|point|points)\b",
        lambda p: False,
        "the planner has no stage for it",
    ),
)


@dataclass
class Audit:
    """``understood``: the parts of the instruction the plan carries out; ``dropped``: those it
    does not, each with the rule's reason."""

    understood: list[str] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)


def audit(instruction: str, plan: Plan) -> Audit:
    """Read ``instruction`` against ``plan`` with :data:`ASPECTS` (each part reported once)."""
    text = " ".join(instruction.lower().replace(",", " , ").split())
    out, seen = Audit(), set()
    for a in ASPECTS:
        for m in re.finditer(a.pattern, text):
            word = m.group(0).strip()
            if (a.kind, word) in seen:
                continue
            seen.add((a.kind, word))
            if a.check(m, plan):
                out.understood.append(f"'{word}' ({a.kind})")
            else:
                out.dropped.append(f"'{word}' ({a.kind}: {a.why})")
    return out


def plan_summary(plan: Plan) -> str:
    """One line: what the plan does, the instruction's parts it carries out and those it leaves out."""
    what = (
        f"a {plan.gait}"
        + (" facing backwards" if plan.facing == "backward" else "")
        + (f" at {plan.speed:g} m/s" if plan.speed is not None else "")
        + (f", turning {plan.turn_deg:+g} deg at the end" if plan.turn_deg else "")
        + "".join(f", {c.kind.replace('_', ' ')} {c.object or ''}".rstrip() for c in plan.contacts)
    )
    got = f"; understood {', '.join(plan.understood)}" if plan.understood else ""
    return what + got + (f"; NOT carried out: {', '.join(plan.dropped)}" if plan.dropped else "")
