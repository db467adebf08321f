"""The built-in geometric planner (the embedded default when no LLM endpoint is configured).

It understands the instruction families the mission needs and returns the same :class:`Plan`
as the LLM planner:

- walk / run / jog / go + to / toward(s) / up to / around / past / along / away from an object, with an
  optional distance in words or digits ("walk four meters toward the table");
- jump onto, step (up) onto, climb onto, step off / climb down from / jump off (starting on its top), sit (down) on (and
  stand up again), stand next to / beside an object;
- a zig-zag, a curve (bowing to the left, or to the right if said) or a winding path toward an object or
  along a straight walk;
- manners and paces the prior learnt ("slowly", "quickly", "happily", "like an old person": planning.audit);
- turn left / right / around, in place or at the end of a walk ("walk to the table and turn around");
- circle an object, go around it (once, twice, N times; to the far side with "behind"), stay to its left / right;
- plain motions without an object ("walk forward 3 m", "wave", "dance", "jump", "crouch").
"""

from __future__ import annotations

import math
import re

import numpy as np

from .audit import ALONG, PACES, REPEAT, RETURN, manner_of, times_of
from .plan import Contact, Plan, PlanError, SceneDescription, Stage, Waypoint, heading_vector
from .refine import GAITS, OVER_LANDING, OVER_SPEED, inflated_rects, point_in_rect

NUMBERS = {
    "zero": 0,
    "half": 0.5,
    "a": 1,
    "an": 1,
    "one": 1,
    "two": 2,
    "three": 3,
    "four": 4,
    "five": 5,
    "six": 6,
    "seven": 7,
    "eight": 8,
    "nine": 9,
    "ten": 10,
    "eleven": 11,
    "twelve": 12,
    "fifteen": 15,
    "twenty": 20,
}
SYNONYMS = {
    "couch": "sofa",
    "desk": "table",
    "seat": "chair",
    "crate": "box",
    "cube": "box",
    "stair": "step",
    "stage": "platform",
    "bench": "stool",
}
STAGE_PROMPTS = {  # the stages' own prompts: the corpus' captions of those activities (DATA.md)
    "sit": "a person sits down on a chair",
    "jump": "a person jumps forward",
    "jump_over": "a person runs and jumps over something",
    "step": "a person climbs up onto a platform",
}
TURN_PROMPTS = {
    "around": "a person turns around in place",
    "left": "a person turns left in place",
    "right": "a person turns right in place",
}
PLAIN = {
    "wave": "a person waves with the right hand",
    "dance": "a person dances",
    "jump": "a person jumps in place",
    "kick": "a person kicks",
    "punch": "a person punches",
    "crouch": "a person crouches down",
    "squat": "a person crouches down",
    "stand": "a person stands still",
    "spin": "a person spins around",
    "backflip": "a person does a backflip",
    "cartwheel": "a person does a cartwheel",
}
SUPPORTED = (
    "walk/run [backwards] to|toward|around|past|away from <object> [N meters]",
    "walk to|away from <object> [and turn around] and [walk|come] back",
    "circle <object> [once|twice|N times]",
    "walk in a zig-zag|curve|winding path to <object>",
    "walk along <object>",
    "walk around <object> and stop behind it",
    "stay to the left|right of <object>",
    "jump onto <object>",
    "step onto <object>",
    "climb onto <object>",
    "step off|climb down from|get down from|jump off <object> (starting on its top)",
    "sit on <object> [then stand up]",
    "... and sit down",
    "take a seat",
    "stand next to <object>",
    "slowly|quickly|happily|sadly|wearily|proudly|timidly|... (manners)",
    "turn left|right|around",
    "walk|run forward|backwards N meters",
    "wave|dance|jump|kick|crouch ...",
)

# "step off the box", "climb down from the platform", "get down from the box": down off the top
DOWN = (
    r"\b(step(s|ping)?|climb(s|ing)?|get(s|ting)?|jump(s|ing)?|hop(s|ping)?|leap(s|ing)?)\s+(back\s+)?"
    r"(off(\s+of)?|down\s+(from|off(\s+of)?))\s+(the|a|an|this|that|it)\b"
)
DOWN_LANDING, DOWN_WALK_ON = 0.45, 0.8  # m: the feet land this far past the top's edge, then walk on this far
JUMP_DOWN_REACH = 0.35  # m: a jump down lands this much farther out than a step down
LANDING_DEPTH = 0.35  # m: a jump onto an object lands this far inside its edge (or on the centre of a small one)
_NUM = r"(\d+(?:\.\d+)?|" + "|".join(sorted(NUMBERS, key=len, reverse=True)) + r")"
_DIST = re.compile(_NUM + r"(?:\s+and\s+a\s+half)?\s*(?:-\s*)?(m|meters?|metres?|steps?|feet|foot|ft)\b")


def named_object(instruction: str, kinds) -> str | None:
    """The first object kind of ``kinds`` the instruction names (synonyms included): "hop onto the
    crate" -> "box"."""
    for word in re.findall(r"[a-z]+", instruction.lower()):
        w = SYNONYMS.get(word, word)
        if w in kinds:
            return w
    return None


def distance_away(instruction: str) -> float | None:
    """How far away the instruction puts its object: "a table two meters away" -> 2.0."""
    m = re.search(r"(\S+\s+(?:and a half\s+)?(?:m|meters?|metres?))\s+away", instruction.lower())
    return parse_distance(m.group(1)) if m else None


OBJECT_DISTANCE = 2.5  # m: an object named without a position stands this far ahead of the start


def object_position(instruction: str) -> tuple[float, float]:
    """(x, z) of an object the user named without a position: straight ahead of the start (+Z),
    as far as the instruction says ("a table two meters away") or :data:`OBJECT_DISTANCE`."""
    d = distance_away(instruction)
    return (0.0, float(d) if d else OBJECT_DISTANCE)


def parse_distance(text: str) -> float | None:
    """'four meters' -> 4.0, '2.5 m' -> 2.5, 'three and a half meters' -> 3.5, '3 steps' -> 2.1."""
    m = _DIST.search(text)
    if not m:
        return None
    word, unit = m.group(1), m.group(2)
    v = float(word) if word[0].isdigit() else float(NUMBERS[word])
    if "and a half" in m.group(0):
        v += 0.5
    if unit.startswith("step"):
        v *= 0.7
    elif unit in ("feet", "foot", "ft"):
        v *= 0.3048
    return v


OBJECT_WORDS = set(SYNONYMS) | set(SYNONYMS.values())  # nouns that name an object ("the table", "a crate")
SIDES = {"left": 1.0, "right": -1.0}  # seen from the start, facing its heading: left is +90 degrees
ARTICLES = {"the", "a", "an", "that", "this"}


def _refs(o) -> set[str]:
    """The words an instruction may call object ``o`` by: its name (whole and by word), its kind."""
    name = o.name.lower()
    return {name, *re.split(r"[\s_\-]+", name), *([o.kind.lower()] if o.kind else [])} - {""}


def _named(word: str, o) -> bool:
    refs = _refs(o)
    return word in refs or SYNONYMS.get(word, word) in refs or word.rstrip("s") in refs


def find_object(text: str, scene: SceneDescription):
    """The scene object the instruction refers to. A reference is "the|a|an [MODIFIER] NOUN" whose
    noun is an object's name, a word of it or its kind (or a synonym), narrowed by a colour ("the
    red box"), a word of a name ("the desk chair") or a side seen from the start ("the left
    chair"); without one, an object named anywhere in the text ("walk to chair_2"); else None. A
    reference that fits no object of the scene or several, or references to two different objects
    (the built-in planner plans one), are a :class:`PlanError` naming them."""
    objects = list(scene.objects)
    names = ", ".join(o.name for o in objects) or "none"
    found: dict[str, object] = {}  # reference -> object
    for clause in re.split(r"[,;:.!?]", text.lower()):  # a reference does not cross punctuation
        _references(re.findall(r"[a-z_]+", clause), objects, scene, names, found)
    distinct = {id(o): (w, o) for w, o in found.items()}
    if len(distinct) > 1:
        (w1, _), (w2, _) = list(distinct.values())[:2]
        raise PlanError(
            f"'{w1}' and '{w2}' are two objects: the built-in planner plans an instruction about one "
            "object; configure an LLM endpoint (MI_MSDI_LLM_BASE_URL) for several"
        )
    if found:
        return next(iter(found.values()))
    for w in re.findall(r"[a-z_]+", text.lower()):  # a name without an article ("walk to chair_2")
        hits = [o for o in objects if _named(w, o)]
        if len(hits) == 1:
            return hits[0]
    return None


def _references(tokens: list[str], objects: list, scene: SceneDescription, names: str, found: dict) -> None:
    """The references "the|a|an [MODIFIER] NOUN" among one clause's ``tokens``, resolved into
    ``found`` (reference -> object); one that fits no object or several is a PlanError."""
    for i, noun in enumerate(tokens):
        if not (noun in OBJECT_WORDS or any(_named(noun, o) for o in objects)):
            continue
        if noun == "seat" and i >= 2 and tokens[i - 2] in ("take", "takes", "taking", "have", "has"):
            continue  # "take a seat": sitting, not an object
        if i >= 1 and tokens[i - 1] in ARTICLES:
            mod, first = None, i - 1
        elif i >= 2 and tokens[i - 2] in ARTICLES:
            mod, first = tokens[i - 1], i - 2
        else:  # no article: a verb ("step onto ..."), or a bare name (below)
            continue
        hits = [o for o in objects if _named(noun, o)]
        if not hits and mod and any(_named(mod, o) for o in objects):
            continue  # "the platform step(s onto it)": the reference is "the platform", a verb follows
        if mod and hits:
            if mod in SIDES and len(hits) > 1:
                f = heading_vector(scene.heading)
                left = np.array([f[1], -f[0]])  # facing f, +90 degrees
                side = [float(np.dot(np.array(o.center_xz) - np.array(scene.start), left)) * SIDES[mod] for o in hits]
                hits = [hits[int(np.argmax(side))]]
            elif any(mod == o.colour for o in hits):
                hits = [o for o in hits if o.colour == mod]
            elif any(mod in _refs(o) for o in hits):
                hits = [o for o in hits if mod in _refs(o)]
        what = " ".join(tokens[first : i + 1])
        if not hits:
            raise PlanError(f"'{what}' matches no object of the scene (objects: {names}); name one of them")
        if len(hits) > 1:
            raise PlanError(
                f"'{what}' matches {len(hits)} objects ({', '.join(o.name for o in hits)}); refer to one "
                "by its name, its colour or as the left or right one"
            )
        found[what] = hits[0]


def _approach_point(obj, start: np.ndarray, clearance: float) -> np.ndarray:
    """The point at ``clearance`` outside the object's footprint on the side facing ``start``."""
    cx, cz = obj.center_xz
    hx = (obj.aabb_max[0] - obj.aabb_min[0]) / 2
    hz = (obj.aabb_max[2] - obj.aabb_min[2]) / 2
    d = start - np.array([cx, cz])
    if np.linalg.norm(d) < 1e-6:
        d = np.array([0.0, -1.0])
    d = d / np.linalg.norm(d)
    # distance from the centre to the box boundary along d
    tb = min(hx / abs(d[0]) if abs(d[0]) > 1e-9 else math.inf, hz / abs(d[1]) if abs(d[1]) > 1e-9 else math.inf)
    return np.array([cx, cz]) + d * (tb + clearance)


# m: beside the long side this far out, from this far before one end to as far past the other (the
# corner onto the side is rounded at the plan's turn-rate limit, so the walk joins the side near the end)
ALONG_CLEARANCE, ALONG_RUN = 0.6, 0.6


def _along(obj, start: np.ndarray) -> list[np.ndarray]:
    """Two waypoints beside ``obj``'s long side nearer ``start``, ALONG_CLEARANCE out from its
    footprint: ALONG_RUN before the end nearer ``start``, then ALONG_RUN past the other end."""
    c = np.array(obj.center_xz)
    half = np.array([(obj.aabb_max[0] - obj.aabb_min[0]) / 2, (obj.aabb_max[2] - obj.aabb_min[2]) / 2])
    axis = 0 if half[0] >= half[1] else 1  # the long side runs along x or along z
    across = 1 - axis
    side = np.zeros(2)
    side[across] = 1.0 if start[across] >= c[across] else -1.0
    run = np.zeros(2)
    run[axis] = 1.0
    first = -1.0 if start[axis] <= c[axis] else 1.0
    beside = c + side * (half[across] + ALONG_CLEARANCE)
    return [beside + run * first * (half[axis] + ALONG_RUN), beside - run * first * (half[axis] + ALONG_RUN)]


def _landing_point(obj, start: np.ndarray, depth: float = LANDING_DEPTH) -> np.ndarray:
    """Where a jump onto ``obj`` lands: ``depth`` inside the footprint's edge on the side facing
    ``start``, or the centre when the object is smaller than that (a box). A jump to the centre of
    a 1.5-m platform would fly 1.6 m."""
    c = np.array(obj.center_xz, float)
    edge = _approach_point(obj, start, 0.0)
    d = float(np.linalg.norm(edge - c))
    return c if d <= depth else c + (edge - c) * (d - depth) / d


def _clear_endpoint(
    start: np.ndarray, end: np.ndarray, scene: SceneDescription, notes: list[str], radius: float = 0.3
) -> np.ndarray:
    """Pull an end point that would stand inside an object back along the path until it is clear."""
    rects = inflated_rects(scene, radius)
    blocking = sorted(r[0] for r in rects if point_in_rect(end, r))
    if not blocking:
        return end
    d = end - start
    length = float(np.linalg.norm(d))
    for k in range(1, int(length / 0.05) + 1):
        p = end - d / length * (0.05 * k)
        if not any(point_in_rect(p, r) for r in rects):
            notes.append(f"stopped {0.05 * k:.2f} m short so as not to end inside {blocking}")
            return p
    return start


ZIGZAG_SIDE, ZIGZAG_LEG = 0.5, 1.2  # m: a zig-zag swings this far to either side of the line, a turn every this far


def _zigzag(a: np.ndarray, b: np.ndarray, scene: SceneDescription, radius: float = 0.3) -> list[np.ndarray]:
    """Waypoints from ``a`` (left out) to ``b`` swinging ZIGZAG_SIDE to alternate sides of the line
    every ZIGZAG_LEG metres (a swing that would stand in an object left out), ending on ``b``."""
    d = b - a
    length = float(np.linalg.norm(d))
    n = max(4, int(round(length / ZIGZAG_LEG)))  # three swings at least
    u = d / max(length, 1e-9)
    left = np.array([u[1], -u[0]])
    rects = inflated_rects(scene, radius)
    swings = [a + d * (k / n) + left * ZIGZAG_SIDE * (1 if k % 2 else -1) for k in range(1, n)]
    return [p for p in swings if not any(point_in_rect(p, r) for r in rects)] + [b]


CURVE_BULGE, CURVE_BULGE_MAX = 0.25, 1.0  # a curve bows out this share of its chord to one side, at most this far (m)
WINDING_SIDE, WINDING_WAVE = 0.4, 2.0  # m: a winding path swings this far to either side, one full wave every this far
CURVE_WORDS = r"curve|curves|curving|curved|arc|arcs|arcing"
WINDING_WORDS = r"winding|winds|weave|weaves|weaving|meander|meanders|meandering|s-shaped|snaking|snakes"


def _curved(
    a: np.ndarray,
    b: np.ndarray,
    scene: SceneDescription,
    winding: bool,
    right: bool = False,
    radius: float = 0.3,
    spacing: float = 0.25,
) -> list[np.ndarray]:
    """Waypoints every ``spacing`` m from ``a`` (left out) to ``b`` along a smooth curve: one bow
    (a circular-looking half sine) of CURVE_BULGE times the chord (at most CURVE_BULGE_MAX m) to
    the left of the line (``right``: to the right), or, ``winding``, a sine of WINDING_SIDE m that
    swings to both sides, a full wave every WINDING_WAVE m (at least one and a half); a point that
    would stand in an object is left out. Ends on ``b``."""
    d = b - a
    length = float(np.linalg.norm(d))
    n = max(4, int(math.ceil(length / spacing)))
    u = d / max(length, 1e-9)
    left = np.array([u[1], -u[0]]) * (-1.0 if right else 1.0)
    s = np.arange(1, n) / n
    if winding:
        waves = max(1.5, round(2 * length / WINDING_WAVE) / 2)
        off = WINDING_SIDE * np.sin(2 * math.pi * waves * s)
    else:
        off = min(CURVE_BULGE * length, CURVE_BULGE_MAX) * np.sin(math.pi * s)
    rects = inflated_rects(scene, radius)
    pts = [a + d * t + left * o for t, o in zip(s, off)]
    return [p for p in pts if not any(point_in_rect(p, r) for r in rects)] + [b]


def plan_builtin(scene: SceneDescription) -> Plan:
    text = " ".join(scene.instruction.lower().replace(",", " ").split())
    start = np.array(scene.start, float)
    fwd = heading_vector(scene.heading)
    run = bool(re.search(r"\b(run|runs|running|jog|jogs|jogging|sprint)\b", text))
    gait_word = "runs" if run else "walks"
    gait = "run" if run else "walk"
    obj = find_object(scene.instruction, scene)
    dist = parse_distance(text)
    zig = bool(re.search(r"\bzig-?zag", text))  # a path shape: swings from side to side of the line (_zigzag)
    curve = re.search(rf"\b({CURVE_WORDS})\b", text)  # path shapes: a bow to one side, or winding (_curved)
    winding = re.search(rf"\b({WINDING_WORDS})\b", text)
    bow_right = bool(curve and re.search(r"\b(to the |on the )?right\b", text[curve.end() : curve.end() + 24]))

    def shaped(a, b):  # the path from a to b in the instruction's shape
        if zig:
            return [a, *_zigzag(a, b, scene)]
        if curve or winding:
            return [a, *_curved(a, b, scene, winding=bool(winding) and not curve, right=bow_right)]
        return [a, b]

    notes = ["planned by the built-in geometric planner (no LLM endpoint configured)"]

    turn_m = re.search(r"\bturn(s|ing)?\b[^,.]*?\b(around|left|right)\b", text)  # "turn 45 degrees to the left" too
    end_turn = {"around": 180.0, "left": 90.0, "right": -90.0}[turn_m.group(2)] if turn_m else 0.0
    deg_m = re.search(r"(\d+(?:\.\d+)?)\s*(?:degrees?|deg|°)", text)
    if turn_m and deg_m and turn_m.group(2) != "around":
        end_turn = math.copysign(float(deg_m.group(1)), end_turn)

    pace, manners = manner_of(text)

    def mannered(prompt):  # "a person walks slowly forward happily": the prior learnt both
        moves = re.search(r"\b(walks|runs)\b( forward| backwards)?", prompt)
        if not moves or not (pace or manners):
            return prompt, False
        verb, way = moves.group(1), moves.group(2) or ""
        return prompt[: moves.start()] + verb + (f" {pace}" if pace else "") + way + "".join(
            f" {m}" for m in manners
        ) + prompt[moves.end() :], True

    def plan(
        points,
        prompt,
        g=gait,
        contacts=(),
        frames=None,
        facing="forward",
        turn=0.0,
        stand_up=False,
        speed=None,
        stages=(),
    ):
        wps = [Waypoint(float(i), float(p[0]), float(p[1])) for i, p in enumerate(points)]
        if turn and not stages and g in ("walk", "run") and len(points) > 1 and "turn" not in prompt:
            stages = [("move", prompt)]  # the walk, then the turn on the spot with its own prompt
        if turn and "turn" not in prompt:
            prompt += " and turns around" if abs(turn) >= 150 else " and turns left" if turn > 0 else " and turns right"
        prompt, paced = mannered(prompt)
        if paced and pace is not None:
            speed = PACES[pace] * (GAITS[g][0] / GAITS["walk"][0] if g == "run" else 1.0)
        if stages and turn:
            stages = [
                *stages,
                ("turn", TURN_PROMPTS["around" if abs(turn) >= 150 else "left" if turn > 0 else "right"]),
            ]
        return Plan(
            wps,
            prompt,
            frames,
            list(contacts),
            g,
            "builtin",
            notes,
            facing=facing,
            turn_deg=turn,
            speed=speed,
            stand_up=stand_up,
            stages=[Stage(a, mannered(p)[0]) for a, p in stages],
        )

    def need_obj(verb):
        if obj is None:
            names = [o.name for o in scene.objects] or ["none"]
            raise PlanError(
                f"the built-in planner needs an object to {verb}; none of the scene's objects "
                f"({', '.join(names)}) is named in {scene.instruction!r}"
            )
        return obj

    # -- contacts on an object ---------------------------------------------------------------
    if re.search(r"\b(jump(s|ing)?|leaps?|leaping|hops?|hopping)\s+over\b", text):
        o = need_obj("jump over")
        c = np.array(o.center_xz)
        u = c - start
        u = u / max(float(np.linalg.norm(u)), 1e-9)
        far = _approach_point(o, c + 10.0 * u, 0.0)  # where the line from the start leaves the footprint
        land = far + u * (OVER_LANDING + 1.2)  # landed, and the run-out to a stop
        return plan(
            [start, _approach_point(o, start, 0.9), land],
            "a person jumps forward",
            "jump",
            [Contact("jump_over", 2.0, o.name)],
            turn=end_turn,
            speed=OVER_SPEED,
            stages=[("move", "a person runs forward"), ("jump", STAGE_PROMPTS["jump_over"])],
        )
    if re.search(r"\bjump(s|ing)?\s+(up\s+)?(onto|on to|on top of|on)\b", text):
        o = need_obj("jump onto")
        a = _approach_point(o, start, 0.9)
        return plan(
            [start, a, _landing_point(o, start)],
            "a person jumps forward",
            "jump",
            [Contact("feet_on_top", 3.0, o.name)],
            turn=end_turn,
            stages=[("move", f"a person {gait_word} forward"), ("jump", STAGE_PROMPTS["jump"])],
        )
    down = re.search(DOWN, text)
    if down:  # starts on the object's top, steps (or jumps) down off its edge ahead, walks on
        jump = down.group(1).startswith(("jump", "hop", "leap"))
        o = need_obj("jump off" if jump else "step off")
        c = np.array(o.center_xz)
        edge = _approach_point(o, c + 10.0 * fwd, 0.0)  # where the way ahead leaves the top
        land = DOWN_LANDING + (JUMP_DOWN_REACH if jump else 0.0)
        return plan(
            [c, edge + fwd * land, edge + fwd * (land + DOWN_WALK_ON)],
            "a person jumps forward" if jump else "a person climbs down from a platform",
            "jump" if jump else "step",
            [Contact("start_on_top", 0.0, o.name)],
            turn=end_turn,
        )
    if re.search(
        r"\b(step(s|ping)?\s+(up\s+)?(onto|on to|on top of|on)|climb(s|ing)?\s+(up\s+)?(onto|on to|on top of|on))\b",
        text,
    ):
        o = need_obj("step onto")
        a = _approach_point(o, start, 0.6)
        return plan(
            [start, a, np.array(o.center_xz)],
            "a person walks forward and steps up",
            "step",
            [Contact("feet_on_top", 3.0, o.name)],
            turn=end_turn,
            stages=[("move", "a person walks forward"), ("step", STAGE_PROMPTS["step"])],
        )
    if re.search(r"\bsit(s|ting)?\s+(down\s+)?(on|onto|in)\b|\bsit(s|ting)?\s+down\b|\btakes?\s+a\s+seat\b", text):
        o = need_obj("sit on")
        c = np.array(o.center_xz)  # in from the side the seat opens to, so the back ends at the backrest
        side = start if o.front is None else c + 10.0 * np.array(o.front)
        way = (
            [_approach_point(o, side, 0.5)]
            if o.front is None
            else [_approach_point(o, side, 1.0), _approach_point(o, side, 0.45)]
        )  # a straight last approach
        up = bool(re.search(r"\b(stand|stands|standing|get|gets|getting)\s+(back\s+)?up\b|\brises?\b", text))
        back = bool(re.search(r"\bbackwards?\b", text))  # backs up to the seat: no turn before sitting
        how = "a person walks backwards, sits down" if back else "a person walks forward, turns around, sits down"
        # the walk's prompt covers the turn on the spot too (the corpus' turns in place bend the arms); a
        # sit that stands up again keeps its one prompt: with a stand-up stage, MSDI held the rise
        # 0.14-0.17 m below the plan (bench/stage_trace.py; the prior's "stands up" is seated at high noise)
        stages = (
            []
            if up
            else [("move", f"a person {gait_word} {'backwards' if back else 'forward'}"), ("sit", STAGE_PROMPTS["sit"])]
        )
        return plan(
            [start, *way, c],
            how + (" and stands up again" if up else ""),
            "sit",
            [Contact("pelvis_on_seat", 3.0, o.name)],
            facing="backward" if back else "forward",
            stand_up=up,
            stages=stages,
        )
    if re.search(r"\b(stand|stands|go|goes|walk|walks|run|runs)\b.*\b(next to|beside|by)\b", text) and obj is not None:
        a = _approach_point(obj, start, 0.45)
        return plan(
            [start, a], f"a person {gait_word} forward and stops", gait, [Contact("stand_next_to", 2.0, obj.name)]
        )

    # -- turning in place ----------------------------------------------------------------------
    if turn_m and not re.search(r"\b(walk|walks|run|runs|go|goes)\b", text):
        side = turn_m.group(2)
        return plan([start], TURN_PROMPTS[side], "turn", frames=60, turn=end_turn)

    # -- locomotion relative to an object ------------------------------------------------------
    # (sneak .. limp: manners planning.audit refuses as not learnt, so the refusal names them; zig-zag: a path)
    loco = re.search(
        r"\b(walk|walks|walking|run|runs|running|jog|jogs|go|goes|move|moves|head|heads|sprint|"
        r"circle|circles|circling|stay|stays|keep|keeps|stroll|strolls|wander|wanders|stride|strides|"
        r"sneak|sneaks|tiptoe|tiptoes|creep|creeps|march|marches|limp|limps|zig-?zags?|"
        rf"{CURVE_WORDS}|{WINDING_WORDS})\b",
        text,
    )
    if loco and obj is not None:
        back = bool(re.search(r"\b(backward|backwards)\b", text))  # facing against the path ("walk back to" is not)
        facing, way = ("backward", "backwards") if back else ("forward", "forward")
        # "... and walk back", "... and back", "... and return" (audit.RETURN): there and back again,
        # with a stop and a turn on the spot where the path reverses (planning.refine.split_at_reversals)
        ret = re.search(RETURN, text)

        def and_back(points, prompt):
            if not ret:
                return points, prompt, end_turn
            return list(points) + list(points[-2::-1]), f"{prompt}, turns around and {gait_word} back", 0.0

        c = np.array(obj.center_xz)
        to_obj = c - start
        d_obj = float(np.linalg.norm(to_obj))
        u = to_obj / d_obj if d_obj > 1e-6 else fwd
        circle = re.search(r"\b(circle|circles|circling)\b", text)
        if re.search(r"(?<!turn )(?<!turns )(?<!turning )\baround\s+(the|it|a|an|this|that)\b", text) or circle:
            # an ellipse around the object at a clearance, counter-clockwise seen from above: the
            # whole loop ("circles it once", "walks around it"), or half of it to the far side
            # ("around ... and stop behind it")
            hx = (obj.aabb_max[0] - obj.aabb_min[0]) / 2 + 0.8
            hz = (obj.aabb_max[2] - obj.aabb_min[2]) / 2 + 0.8
            ang0 = math.atan2(start[0] - c[0], start[1] - c[1])
            behind = bool(re.search(r"\b(behind|far side|other side)\b", text))
            sweep, pts = (math.pi, 7) if behind else (2 * math.pi, 13)
            rep = re.search(REPEAT, text)
            times = 1 if behind or rep is None else times_of(rep)  # "around the table twice": that many loops
            ring = [
                c + np.array([hx * math.sin(ang0 + a), hz * math.cos(ang0 + a)])
                for a in np.linspace(0, sweep * times, (pts - 1) * times + 1)[1:]
            ]
            what = f"a person {gait_word}{' backwards' if back else ''} around {'to the far side' if behind else 'in a circle'}"
            return plan([start] + ring, what, gait, facing=facing, turn=end_turn)
        side_m = re.search(r"\b(stay|stays|keep|keeps|pass|passes)\b.*\b(left|right)\s+(of|side of)\b", text)
        if side_m:  # stay on that side of the object while walking past it
            left = np.array([u[1], -u[0]])  # facing u, left is +90 deg
            side = left if side_m.group(2) == "left" else -left
            half = max(obj.aabb_max[0] - obj.aabb_min[0], obj.aabb_max[2] - obj.aabb_min[2]) / 2
            beside = c + side * (half + 0.7)
            end = beside + u * (dist or 1.5)
            return plan([start, beside, end], f"a person {gait_word} {way}", gait, facing=facing, turn=end_turn)
        if re.search(ALONG, text):  # beside its long side, end to end
            return plan(
                [start, *_along(obj, start)],
                f"a person {gait_word} {way}",
                gait,
                [Contact("walk_along", 2.0, obj.name)],
                facing=facing,
                turn=end_turn,
            )
        if re.search(r"\bpast\b", text):
            side = np.array([u[1], -u[0]])
            half = max(obj.aabb_max[0] - obj.aabb_min[0], obj.aabb_max[2] - obj.aabb_min[2]) / 2
            beside = c + side * (half + 0.7)
            return plan(
                [start, beside, beside + u * (dist or 2.0)],
                f"a person {gait_word} {way}",
                gait,
                facing=facing,
                turn=end_turn,
            )
        if re.search(r"\baway\s+from\b", text):
            points, prompt, turn = and_back(
                [start, _clear_endpoint(start, start - u * (dist or 3.0), scene, notes)], f"a person {gait_word} {way}"
            )
            return plan(points, prompt, gait, facing=facing, turn=turn)
        if re.search(r"\b(to|toward|towards|up to|at)\b", text):
            if dist is not None:  # "walk four meters toward the table": that far, around it if needed
                points, prompt, turn = and_back(
                    [start, _clear_endpoint(start, start + u * dist, scene, notes)], f"a person {gait_word} {way}"
                )
                return plan(points, prompt, gait, facing=facing, turn=turn)
            end = _approach_point(obj, start, 0.45)
            path = shaped(start, end)
            points, prompt, turn = and_back(path, f"a person {gait_word} {way}")
            return plan(points, prompt if ret else prompt + " and stops", gait, facing=facing, turn=turn)

    # -- plain motions ---------------------------------------------------------------------------
    if loco:
        back = bool(re.search(r"\b(backward|backwards|back)\b", text))
        d = dist if dist is not None else 3.0
        way = -fwd if back else fwd
        left = np.array([fwd[1], -fwd[0]])  # facing +Z, left is +X
        if re.search(r"\bleft\b", text) and not back and not curve:  # ("curve to the left": the bow's side)
            way = left
        if re.search(r"\bright\b", text) and not back and not curve:
            way = -left
        prompt = f"a person {gait_word} {'backwards' if back else 'forward'}"
        end = _clear_endpoint(start, start + way * d, scene, notes)
        return plan(shaped(start, end), prompt, gait, facing="backward" if back else "forward", turn=end_turn)
    for verb, prompt in PLAIN.items():
        if re.search(rf"\b{verb}(s|es|ing)?\b", text):
            return plan([start], prompt, "other", frames=80)
    raise PlanError(
        f"the built-in planner does not understand {scene.instruction!r}; it knows: "
        + "; ".join(SUPPORTED)
        + ". Configure an LLM endpoint (MI_MSDI_LLM_BASE_URL) for free text."
    )
