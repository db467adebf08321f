"""Scene descriptions handed to planners, and the plan they return (one JSON schema for both the
LLM and the built-in planner).

Coordinates: metres, Y up, floor y = 0; positions on the floor are (x, z). A heading of 0 faces
+Z; positive headings turn left (toward +X). Times in seconds.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field

import numpy as np
from ..errors import UserError

MAX_WAYPOINTS = 64
MAX_FRAMES = 600  # 30 s at 20 fps
WORLD_LIMIT = 50.0  # |x|, |z| in metres
MIN_SPEED, MAX_SPEED = 0.2, 6.0  # m/s: the cruise speeds a plan may ask for
CONTACT_KINDS = (
    "feet_on_floor",
    "feet_on_top",
    "pelvis_on_seat",
    "hands_on_top",
    "stand_next_to",
    "jump_over",
    "walk_along",  # the path follows the object's long side, end to end, at a clearance
    "start_on_top",  # the motion starts standing on the object's top and steps down from it
)
SUPPORT_CONTACTS = ("feet_on_top", "start_on_top")  # the contacts that stand the feet on an object's top
STAGE_ACTIONS = {  # a stage's action -> the gaits whose trajectory has that phase (planning.refine.stage_frames)
    "move": ("walk", "run", "jump", "step", "sit"),  # from the start: the approach
    "sit": ("sit",),  # from the end of the turn before sitting down (or of the still pause, backing up to the seat)
    "stand_up": ("sit",),  # from the end of the seated hold (a plan with stand_up)
    "jump": ("jump",),  # from the run-up's last steps before the take-off
    "step": ("step",),  # from the last steps before stepping up
    "turn": ("walk", "run", "jump", "step"),  # the explicit turn on the spot at the end (turn_deg)
}


class PlanError(UserError):
    """A plan (from an LLM or a file) violates the schema or the scene."""


@dataclass
class ObjectInfo:
    name: str
    aabb_min: tuple[float, float, float]
    aabb_max: tuple[float, float, float]
    support: float | None = None  # height of the surface to sit or stand on (seat, top); None: the top
    front: tuple[float, float] | None = None  # floor direction (x, z) a seat opens toward (away from its back)
    kind: str | None = None  # what it is ("chair"), when known: instructions may call it that
    colour: str | None = None  # its colour as a word ("red"), when known: instructions may call it that

    @property
    def top_height(self) -> float:
        return float(self.aabb_max[1])

    @property
    def support_height(self) -> float:
        """Where a pelvis sits or feet stand: the seat of a chair, not its backrest."""
        return float(self.support) if self.support is not None else self.top_height

    @property
    def footprint(self) -> list[tuple[float, float]]:
        (x0, _, z0), (x1, _, z1) = self.aabb_min, self.aabb_max
        return [(x0, z0), (x1, z0), (x1, z1), (x0, z1)]

    @property
    def center_xz(self) -> tuple[float, float]:
        return ((self.aabb_min[0] + self.aabb_max[0]) / 2, (self.aabb_min[2] + self.aabb_max[2]) / 2)

    @classmethod
    def from_object(cls, obj) -> "ObjectInfo":
        lo, hi = obj.aabb
        support = obj.support_height() if hasattr(obj, "support_height") else None
        front = obj.seat_front(support=support) if hasattr(obj, "seat_front") else None
        colour = getattr(obj, "color", None)
        return cls(
            obj.name,
            tuple(map(float, lo)),
            tuple(map(float, hi)),
            support,
            front,
            getattr(obj, "kind", None),
            colour_word(colour) if colour is not None else None,
        )


COLOURS = {
    "red": (0.7, 0.1, 0.1),
    "green": (0.15, 0.5, 0.15),
    "blue": (0.15, 0.25, 0.7),
    "yellow": (0.8, 0.7, 0.1),
    "orange": (0.85, 0.45, 0.1),
    "brown": (0.45, 0.3, 0.18),
    "black": (0.05, 0.05, 0.05),
    "white": (0.9, 0.9, 0.9),
    "grey": (0.5, 0.5, 0.5),
    "purple": (0.45, 0.15, 0.55),
    "pink": (0.9, 0.5, 0.6),
}


def colour_word(rgb) -> str:
    """The nearest of :data:`COLOURS` to a linear RGB colour in [0, 1]."""
    r = np.asarray(rgb, float)[:3]
    return min(COLOURS, key=lambda k: float(((np.asarray(COLOURS[k]) - r) ** 2).sum()))


@dataclass
class SceneDescription:
    instruction: str
    start: tuple[float, float] = (0.0, 0.0)  # pelvis x, z
    heading: float = 0.0  # radians
    objects: list[ObjectInfo] = field(default_factory=list)
    pelvis_height: float = 0.93  # standing pelvis height above the floor
    fps: float = 20.0
    seat_offset: float = 0.12  # pelvis joint above the seat surface when seated (the body's own: BodyModel)

    def __post_init__(self):
        sx, sz = self.start
        if not all(math.isfinite(float(v)) and abs(float(v)) <= WORLD_LIMIT for v in (sx, sz)):
            raise PlanError(f"start = {self.start}: expected finite X,Z within +-{WORLD_LIMIT:g} m")
        if not math.isfinite(float(self.heading)):
            raise PlanError(f"heading = {self.heading}: expected a finite angle")
        if not (math.isfinite(self.pelvis_height) and 0.2 < self.pelvis_height < 3.0):
            raise PlanError(f"pelvis_height = {self.pelvis_height}: expected a standing height in (0.2, 3) m")
        if not (math.isfinite(self.seat_offset) and 0.0 <= self.seat_offset < self.pelvis_height):
            raise PlanError(f"seat_offset = {self.seat_offset}: expected a height in [0, pelvis_height) m")

    @classmethod
    def of_body(cls, instruction: str, objects: list[ObjectInfo], body, **kw) -> "SceneDescription":
        """The scene as ``body`` (a :class:`mi_msdi.body.models.BodyModel`) sees it: its standing
        pelvis height above the floor and its pelvis above a seat, so that ``mi-msdi plan`` and
        ``mi-msdi generate`` plan the same trajectory for the same body."""
        return cls(
            instruction,
            objects=objects,
            pelvis_height=float(body.rest_joints()[0, 1]) + body.floor_offset(),
            seat_offset=body.seat_offset(),
            **kw,
        )

    def to_json(self) -> dict:
        return {
            "instruction": self.instruction,
            "fps": self.fps,
            "human": {
                "start": {"x": self.start[0], "z": self.start[1]},
                "heading_deg": math.degrees(self.heading),
                "standing_pelvis_height": self.pelvis_height,
                "seated_pelvis_above_seat": self.seat_offset,
            },
            "floor": {"y": 0.0},
            "objects": [
                {
                    "name": o.name,
                    **({"kind": o.kind} if o.kind else {}),
                    **({"colour": o.colour} if o.colour else {}),
                    "aabb_min": list(o.aabb_min),
                    "aabb_max": list(o.aabb_max),
                    "footprint_xz": [list(p) for p in o.footprint],
                    "top_height": o.top_height,
                    "support_height": o.support_height,
                    **({"seat_front_xz": list(o.front)} if o.front is not None else {}),
                }
                for o in self.objects
            ],
        }

    def find(self, name: str) -> ObjectInfo | None:
        for o in self.objects:
            if o.name == name:
                return o
        return None


@dataclass
class Waypoint:
    t: float
    x: float
    z: float
    y: float | None = None  # pelvis height above the floor, optional


@dataclass
class Contact:
    kind: str
    t: float
    object: str | None = None


@dataclass
class Stage:
    """One phase of a plan with its own motion prompt: the prior samples each stage's frames with
    its text, and the stages are blended across their seams at every denoising step
    (:meth:`mi_msdi.prior.prior.MotionPrior.sample_features`)."""

    action: str  # a key of STAGE_ACTIONS
    prompt: str


@dataclass
class Plan:
    waypoints: list[Waypoint]
    motion_prompt: str
    frames: int | None = None
    contacts: list[Contact] = field(default_factory=list)
    gait: str = "walk"  # walk | run | jump | step | sit | stand | turn | other
    planner: str = "builtin"
    notes: list[str] = field(default_factory=list)
    facing: str = "forward"  # forward: face along the path; backward: walk backwards (face against it)
    turn_deg: float = 0.0  # an explicit change of facing at the end (in place), + = to the left
    speed: float | None = None  # m/s: the cruise speed a manner asks for ("slowly": 0.7); None: the gait's own
    stand_up: bool = False  # a sit that stands up again after its seated hold (gait "sit" only)
    understood: list[str] = field(default_factory=list)  # the instruction's parts the plan carries out (planning.audit)
    dropped: list[str] = field(default_factory=list)  # ... and those it leaves out (only with a best effort)
    # the phases' own prompts, in order (none: motion_prompt throughout)
    stages: list[Stage] = field(default_factory=list)

    def to_json(self) -> dict:
        return asdict(self)

    def contact_object(self, *kinds: str) -> str | None:
        """The object of the plan's first contact of one of ``kinds`` (e.g. "feet_on_top"), or None."""
        return next((c.object for c in self.contacts if c.kind in kinds), None)

    def contact_kind(self, *kinds: str) -> bool:
        """Whether the plan has a contact of one of ``kinds``."""
        return any(c.kind in kinds for c in self.contacts)


PLAN_SCHEMA = {
    "type": "object",
    "required": ["waypoints", "motion_prompt"],
    "properties": {
        "waypoints": {
            "type": "array",
            "minItems": 1,
            "maxItems": MAX_WAYPOINTS,
            "items": {
                "type": "object",
                "required": ["t", "x", "z"],
                "properties": {
                    "t": {"type": "number"},
                    "x": {"type": "number"},
                    "z": {"type": "number"},
                    "y": {"type": ["number", "null"]},
                },
            },
        },
        "frames": {"type": ["integer", "null"], "minimum": 1, "maximum": MAX_FRAMES},
        "motion_prompt": {"type": "string", "maxLength": 200},
        "gait": {"type": "string", "enum": ["walk", "run", "jump", "step", "sit", "stand", "turn", "other"]},
        "facing": {"type": "string", "enum": ["forward", "backward"]},
        "turn_deg": {"type": "number", "minimum": -720, "maximum": 720},
        "speed": {"type": ["number", "null"], "minimum": MIN_SPEED, "maximum": MAX_SPEED},
        "stand_up": {"type": "boolean"},
        "stages": {
            "type": "array",
            "maxItems": len(STAGE_ACTIONS),
            "items": {
                "type": "object",
                "required": ["action", "prompt"],
                "properties": {"action": {"enum": list(STAGE_ACTIONS)}, "prompt": {"type": "string", "maxLength": 200}},
            },
        },
        "contacts": {
            "type": "array",
            "items": {
                "type": "object",
                "required": ["kind", "t"],
                "properties": {
                    "kind": {"enum": list(CONTACT_KINDS)},
                    "t": {"type": "number"},
                    "object": {"type": ["string", "null"]},
                },
            },
        },
    },
}


def _num(v, where: str, lo: float, hi: float) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise PlanError(f"{where} must be a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v) or not lo <= v <= hi:
        raise PlanError(f"{where} = {v} is outside [{lo}, {hi}]")
    return v


def parse_plan(data, scene: SceneDescription, planner: str = "llm") -> Plan:
    """Validate an untrusted plan (dict) against the schema and the scene; never evaluates it."""
    if not isinstance(data, dict):
        raise PlanError(f"plan must be a JSON object, got {type(data).__name__}")
    unknown = set(data) - set(PLAN_SCHEMA["properties"])
    if unknown:
        raise PlanError(f"unknown plan keys {sorted(unknown)}; allowed: {sorted(PLAN_SCHEMA['properties'])}")
    wps = data.get("waypoints")
    if not isinstance(wps, list) or not 1 <= len(wps) <= MAX_WAYPOINTS:
        raise PlanError(f"'waypoints' must be a list of 1..{MAX_WAYPOINTS} objects")
    out = []
    for i, w in enumerate(wps):
        if not isinstance(w, dict) or not {"t", "x", "z"} <= set(w) or set(w) - {"t", "x", "z", "y"}:
            raise PlanError(f"waypoints[{i}] must be an object with t, x, z (and optional y), got {w!r}")
        y = w.get("y")
        out.append(
            Waypoint(
                _num(w["t"], f"waypoints[{i}].t", 0, MAX_FRAMES / scene.fps),
                _num(w["x"], f"waypoints[{i}].x", -WORLD_LIMIT, WORLD_LIMIT),
                _num(w["z"], f"waypoints[{i}].z", -WORLD_LIMIT, WORLD_LIMIT),
                None if y is None else _num(y, f"waypoints[{i}].y", 0.0, 3.0),
            )
        )
    ts = [w.t for w in out]
    if any(b <= a for a, b in zip(ts, ts[1:])):
        raise PlanError(f"waypoint times must increase strictly, got {ts}")
    prompt = data.get("motion_prompt")
    if not isinstance(prompt, str) or not prompt.strip() or len(prompt) > 200:
        raise PlanError("'motion_prompt' must be a non-empty string of at most 200 characters")
    frames = data.get("frames")
    if frames is not None and (
        isinstance(frames, bool) or not isinstance(frames, int) or not 1 <= frames <= MAX_FRAMES
    ):
        raise PlanError(f"'frames' must be an integer in [1, {MAX_FRAMES}] or null, got {frames!r}")
    gait = data.get("gait", "walk")
    if gait not in PLAN_SCHEMA["properties"]["gait"]["enum"]:
        raise PlanError(f"'gait' {gait!r} is not one of {PLAN_SCHEMA['properties']['gait']['enum']}")
    contacts = []
    for i, c in enumerate(data.get("contacts") or []):
        if not isinstance(c, dict) or c.get("kind") not in CONTACT_KINDS:
            raise PlanError(f"contacts[{i}].kind must be one of {CONTACT_KINDS}")
        obj = c.get("object")
        if obj is not None and scene.find(obj) is None:
            raise PlanError(
                f"contacts[{i}] names object {obj!r}, which is not in the scene ({[o.name for o in scene.objects]})"
            )
        contacts.append(Contact(c["kind"], _num(c.get("t"), f"contacts[{i}].t", 0, MAX_FRAMES / scene.fps), obj))
    facing = data.get("facing", "forward")
    if facing not in ("forward", "backward"):
        raise PlanError(f"'facing' {facing!r} is not one of ['forward', 'backward']")
    turn = 0.0 if data.get("turn_deg") is None else _num(data.get("turn_deg"), "turn_deg", -720, 720)
    speed = None if data.get("speed") is None else _num(data.get("speed"), "speed", MIN_SPEED, MAX_SPEED)
    stand_up = data.get("stand_up", False)
    if not isinstance(stand_up, bool) or (stand_up and gait != "sit"):
        raise PlanError(
            f"'stand_up' must be true or false, and true only with gait 'sit' (got {stand_up!r}, gait {gait!r})"
        )
    stages = parse_stages(data.get("stages"), gait, stand_up, turn)
    return Plan(
        out,
        prompt.strip(),
        frames,
        contacts,
        gait,
        planner,
        facing=facing,
        turn_deg=turn,
        speed=speed,
        stand_up=stand_up,
        stages=stages,
    )


def parse_stages(data, gait: str, stand_up: bool, turn: float) -> list[Stage]:
    """Validate a plan's ``stages`` (untrusted list or None): known actions, each once and in the
    order the trajectory has them, each one the plan's gait has (a ``stand_up`` stage needs
    ``stand_up``, a ``turn`` stage a ``turn_deg``)."""
    if data is None:
        return []
    if not isinstance(data, list) or len(data) > len(STAGE_ACTIONS):
        raise PlanError(f"'stages' must be a list of at most {len(STAGE_ACTIONS)} objects")
    out, order = [], list(STAGE_ACTIONS)
    for i, st in enumerate(data):
        if not isinstance(st, dict) or set(st) != {"action", "prompt"}:
            raise PlanError(f"stages[{i}] must be an object with action and prompt, got {st!r}")
        action, prompt = st["action"], st["prompt"]
        if action not in STAGE_ACTIONS:
            raise PlanError(f"stages[{i}].action {action!r} is not one of {order}")
        if not isinstance(prompt, str) or not prompt.strip() or len(prompt) > 200:
            raise PlanError(f"stages[{i}].prompt must be a non-empty string of at most 200 characters")
        if (
            gait not in STAGE_ACTIONS[action]
            or (action == "stand_up" and not stand_up)
            or (action == "turn" and not turn)
        ):
            raise PlanError(
                f"stages[{i}].action {action!r} does not occur in a {gait!r} plan"
                f"{' with stand_up' if stand_up else ''}{f' turning {turn:+g} deg' if turn else ''}"
            )
        if out and order.index(action) <= order.index(out[-1].action):
            raise PlanError(f"stages[{i}].action {action!r}: stages must be distinct and in the order {order}")
        out.append(Stage(action, prompt.strip()))
    return out


def extract_json(text: str, limit: int = 65536):
    """Parse the first JSON object in an LLM reply (plain, or inside a ``` fence)."""
    if len(text) > limit:
        raise PlanError(f"reply is {len(text)} characters, over the {limit} limit")
    s = text.strip()
    if "```" in s:
        parts = s.split("```")
        for p in parts[1::2]:
            p = p[4:] if p.lower().startswith("json") else p
            try:
                return json.loads(p)
            except json.JSONDecodeError:
                continue
    start, end = s.find("{"), s.rfind("}")
    if start < 0 or end <= start:
        raise PlanError("reply contains no JSON object")
    try:
        return json.loads(s[start : end + 1])
    except json.JSONDecodeError as e:
        raise PlanError(f"reply is not valid JSON ({e.msg} at character {e.pos})") from None


def heading_vector(heading: float) -> np.ndarray:
    return np.array([math.sin(heading), math.cos(heading)])
