"""Real captures of the activities beyond walking: CMU sit/stand, climb, jump and turn trials and
holosoma's box climbs, with captions from the sources' own descriptions.

Sources (provenance and licences in DATA.md):

- **CMU** (``../shared/data/cmu``, or ``--cmu-dir``): 68 trials of the CMU Graphics Lab Motion
  Capture Database as gzipped BVH (cgspeed joint names, 0.056444 m per unit, 120 or 24 fps) with
  ``manifest.json`` (per trial: CMU's description, category, frames to skip). CMU's terms: free
  for all uses; credit "The data used in this project was obtained from mocap.cs.cmu.edu. The
  database was created with funding from NSF EIA-0196217."
- **holosoma** (``holosoma-retargeting`` 0.1.0 wheel, Apache-2.0, fetched from the package
  registry with pip into the corpus cache; never imported): ``demo_data/climb/mocap_climb_seq_*``,
  five takes (53-joint world positions, metres, Z up, 120 fps) of climbing onto and down from
  boxes of 0.18-1.0 m. The OMOMO clips beside them fall under OMOMO's own terms and are not read.

Captions: a short clip gets clip-level captions from its description (:func:`cmu_captions`:
"forward jump" -> "a person jumps forward", "walk, 90-degree left turn" -> "a person walks and
turns left", ...); long clips are captioned per segment from what the body does
(:func:`mi_msdi.corpus.build.describe`), and sit/stand trials are also cut into whole actions
(:func:`sit_actions`): a sit-down from 1.5 s standing to 3.5 s seated, a stand-up from 2.5 s
seated to 2 s standing (about the 120 frames a sample of the prior spans, so that a sample for
"sits down" is seen to start standing and end seated), each with its seated pelvis height.
"""

from __future__ import annotations

import gzip
import json
import os
import re
import subprocess
import sys
import zipfile

import numpy as np
import torch

from ..body.models import BodyModel
from ..body.motion import FPS, joint_positions
from ..body.rotations import angle_deg
from ..errors import UserError

CMU_SHARED = os.path.join("..", "shared", "data", "cmu")  # relative to the project root (the team's shared data)
HOLOSOMA = "holosoma-retargeting==0.1.0"
HOLOSOMA_WHEEL = "holosoma_retargeting-0.1.0-py3-none-any.whl"
# holosoma's MOCAP_DEMO_JOINTS (config_types/data_type.py): the order of its 53 joints
HOLOSOMA_JOINTS = (
    "Hips",
    "Spine",
    "Spine1",
    "Neck",
    "Head",
    "LeftShoulder",
    "LeftArm",
    "LeftForeArm",
    "LeftHand",
    *[f"LeftHand{f}{i}" for f in ("Thumb", "Index", "Middle", "Ring", "Pinky") for i in (1, 2, 3)],
    "RightShoulder",
    "RightArm",
    "RightForeArm",
    "RightHand",
    *[f"RightHand{f}{i}" for f in ("Thumb", "Index", "Middle", "Ring", "Pinky") for i in (1, 2, 3)],
    "LeftUpLeg",
    "LeftLeg",
    "LeftFoot",
    "LeftToeBase",
    "RightUpLeg",
    "RightLeg",
    "RightFoot",
    "RightToeBase",
    "LeftFootMod",
    "RightFootMod",
)
HOLOSOMA_TO_SMPLX = {
    0: "Hips",
    1: "LeftUpLeg",
    2: "RightUpLeg",
    3: "Spine",
    4: "LeftLeg",
    5: "RightLeg",
    6: "Spine1",
    7: "LeftFoot",
    8: "RightFoot",
    9: ("Spine1", "Neck"),
    10: "LeftToeBase",
    11: "RightToeBase",
    12: "Neck",
    13: ("LeftShoulder", "LeftArm"),
    14: ("RightShoulder", "RightArm"),
    15: "Head",
    16: "LeftArm",
    17: "RightArm",
    18: "LeftForeArm",
    19: "RightForeArm",
    20: "LeftHand",
    21: "RightHand",
}


class CaptureError(UserError):
    """A capture source is missing or malformed (the message names it and the fix)."""


# -- CMU ----------------------------------------------------------------------------------------------


def cmu_manifest(folder: str) -> list[dict]:
    """The trials of the shared CMU folder (its ``manifest.json``), each with ``file``, ``trial``,
    ``desc``, ``cat``, ``fps``, ``skip_frames``."""
    path = os.path.join(folder, "manifest.json")
    try:
        with open(path) as f:
            items = json.load(f)
    except OSError:
        raise CaptureError(
            f"{path}: not found; give --cmu-dir the folder of the CMU captures (manifest.json and "
            f"bvh/), or --cmu-dir '' to build without them"
        ) from None
    except ValueError as e:
        raise CaptureError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(items, list) or not all(
        isinstance(c, dict) and {"file", "trial", "desc", "cat"} <= set(c) for c in items
    ):
        raise CaptureError(f"{path}: expected a list of trials with file, trial, desc and cat")
    return items


def read_cmu_trial(folder: str, item: dict) -> tuple[np.ndarray, float]:
    """(P (T,22,3) metres, Y up, fps) of one trial of the shared CMU folder."""
    from .sources import read_bvh_as_smplx

    path = os.path.join(folder, item["file"])
    try:
        with gzip.open(path, "rt") as f:
            text = f.read()
    except OSError as e:
        raise CaptureError(f"{path}: cannot read ({e})") from None
    P, fps = read_bvh_as_smplx(path, text)
    return P[int(item.get("skip_frames", 0)) :], fps


# captions of the short trials, from CMU's own description (left/right are swapped for mirrors)
CMU_DESCRIPTIONS = {
    "forward jump": ["a person jumps forward", "someone jumps ahead with both feet", "a person leaps forward"],
    "jump": ["a person jumps in place", "someone jumps up with both feet", "a person jumps"],
    "high jump": ["a person jumps high", "someone jumps up as high as they can", "a person jumps"],
    "jump, balance": ["a person jumps and lands balancing", "someone jumps in place", "a person jumps"],
    "run, leap": ["a person runs and leaps", "someone runs and jumps forward"],
    "run jump stop run": ["a person runs, jumps and runs on", "someone runs and jumps forward"],
    "run jump over": [
        "a person runs and jumps over something",
        "someone jumps over an obstacle",
        "a person jumps forward",
    ],
    "walk, veer left": [
        "a person walks and veers left",
        "someone walks and bends to the left",
        "a person walks forward and turns left",
    ],
    "walk, veer right": [
        "a person walks and veers right",
        "someone walks and bends to the right",
        "a person walks forward and turns right",
    ],
    "walk, 90-degree left turn": [
        "a person walks and turns left",
        "someone walks and makes a 90 degree left turn",
        "a person walks forward and turns left",
    ],
    "walk, 90-degree right turn": [
        "a person walks and turns right",
        "someone walks and makes a 90 degree right turn",
        "a person walks forward and turns right",
    ],
    "walk on uneven terrain": [
        "a person walks on uneven ground",
        "someone walks forward carefully",
        "a person walks forward",
    ],
}
WHOLE_CLIP_SECONDS = 5.0  # trials up to this long are one action: captioned from their description


def cmu_captions(item: dict, seconds: float) -> list[str]:
    """Clip-level captions of a short trial (from its description), or [] when the trial is long
    or its description names several activities: then each segment is described by what it does."""
    if seconds > WHOLE_CLIP_SECONDS:
        return []
    return list(CMU_DESCRIPTIONS.get(item["desc"].strip().lower(), []))


# -- Bandai-Namco ---------------------------------------------------------------------------------------

# the Bandai-Namco Research Motion dataset's skeleton (both parts), by SMPL-X body joint; BVH in cm, Y up
BANDAI_TO_SMPLX = {
    0: "Hips",
    1: "UpperLeg_L",
    2: "UpperLeg_R",
    3: "Spine",
    4: "LowerLeg_L",
    5: "LowerLeg_R",
    6: ("Spine", "Chest"),
    7: "Foot_L",
    8: "Foot_R",
    9: "Chest",
    10: "Toes_L",
    11: "Toes_R",
    12: "Neck",
    13: ("Shoulder_L", "UpperArm_L"),
    14: ("Shoulder_R", "UpperArm_R"),
    15: "Head",
    16: "UpperArm_L",
    17: "UpperArm_R",
    18: "LowerArm_L",
    19: "LowerArm_R",
    20: "Hand_L",
    21: "Hand_R",
}
# the contents read (file name ``dataset-{part}_{content}_{style}_{id}.bvh``) and their captions; the
# dataset's gestures (bow, wave, raise a hand, ...) are left out, as are dataset-1's walk-left/right
# (forward walks that drift a little to one side) and its 1-s dashes
BANDAI_CONTENTS = {
    "walk": ["a person walks forward", "someone walks straight ahead", "a person is walking"],
    "walk-back": ["a person walks backwards", "someone steps backwards", "a person walks backward"],
    "walk-turn-left": [
        "a person walks and turns left",
        "someone walks forward and turns to the left",
        "a person walks in a left curve",
    ],
    "walk-turn-right": [
        "a person walks and turns right",
        "someone walks forward and turns to the right",
        "a person walks in a right curve",
    ],
    "run": ["a person runs forward", "someone jogs ahead", "a person is running"],
}
# the styles, said as a manner ("normal": none)
BANDAI_STYLES = {
    "normal": "",
    "active": "energetically",
    "youthful": "youthfully",
    "childish": "like a child",
    "elderly": "like an old person",
    "old": "like an old person",
    "exhausted": "wearily",
    "tired": "wearily",
    "feminine": "in a feminine way",
    "masculine": "in a masculine way",
    "masculinity": "in a masculine way",
    "happy": "happily",
    "sad": "sadly",
    "angry": "angrily",
    "proud": "proudly",
    "not-confident": "timidly",
    "giant": "with heavy steps",
    "chimpira": "with a swagger",
    "musical": "theatrically",
}
BANDAI_NAME = re.compile(r"dataset-([12])_([a-z-]+?)_([a-z-]+)_(\d+)\.bvh$")


def bandai_takes(folder: str, per_style: int = 5) -> list[dict]:
    """The takes of a Bandai-Namco Research Motion dataset folder (a clone of
    BandaiNamcoResearchInc/Bandai-Namco-Research-Motiondataset, or any folder holding its BVH files)
    with a content of :data:`BANDAI_CONTENTS`: at most ``per_style`` takes (the lowest ids) of each
    content and style, each ``{"path", "name", "content", "style", "labels"}``; the labels are the
    content's captions and the first of them with the style's manner."""
    if not os.path.isdir(folder):
        raise CaptureError(
            f"{folder}: not a folder; give --bandai-dir a clone of "
            "BandaiNamcoResearchInc/Bandai-Namco-Research-Motiondataset (or leave it out)"
        )
    found: dict[tuple[str, str], list[tuple[int, str]]] = {}
    for dirpath, _, names in os.walk(folder):
        for n in names:
            m = BANDAI_NAME.match(n)
            if m and m.group(2) in BANDAI_CONTENTS and m.group(3) in BANDAI_STYLES:
                found.setdefault((m.group(2), m.group(3)), []).append((int(m.group(4)), os.path.join(dirpath, n)))
    if not found:
        raise CaptureError(f"{folder}: no Bandai-Namco BVH files (dataset-1_walk_normal_001.bvh, ...) in it")
    takes = []
    for (content, style), items in sorted(found.items()):
        for _, path in sorted(items)[:per_style]:
            manner = BANDAI_STYLES[style]
            texts = BANDAI_CONTENTS[content]
            takes.append(
                {
                    "path": path,
                    "name": os.path.basename(path)[:-4],
                    "content": content,
                    "style": style,
                    "labels": list(texts) + ([f"{texts[0]} {manner}"] if manner else []),
                }
            )
    return takes


def read_bandai_take(take: dict) -> tuple[np.ndarray, float]:
    """(P (T,22,3) metres, Y up, fps) of one take of :func:`bandai_takes`."""
    from .sources import bvh_to_smplx_positions, read_bvh

    try:
        positions, fps = read_bvh(take["path"])
        return bvh_to_smplx_positions(positions, BANDAI_TO_SMPLX, 0.01), fps
    except (OSError, ValueError) as e:
        raise CaptureError(f"{take['path']}: not a readable Bandai-Namco BVH file ({e})") from None


# -- holosoma ------------------------------------------------------------------------------------------


def holosoma_wheel(cache: str) -> str:
    """The holosoma-retargeting wheel in ``cache``, fetched with pip from the package registry when
    missing (its demo data is read from the zip; the package is never installed or imported)."""
    path = os.path.join(cache, HOLOSOMA_WHEEL)
    if os.path.isfile(path):
        return path
    os.makedirs(cache, exist_ok=True)
    r = subprocess.run(
        [sys.executable, "-m", "pip", "download", "--no-deps", HOLOSOMA, "-d", cache, "-q"],
        capture_output=True,
        text=True,
    )
    if r.returncode != 0 or not os.path.isfile(path):
        raise CaptureError(
            f"pip could not fetch {HOLOSOMA} into {cache} ({(r.stderr or '').strip()[-200:]}); "
            f"put {HOLOSOMA_WHEEL} there, or build with --no-holosoma"
        )
    return path


def read_holosoma_climbs(wheel: str) -> list[tuple[str, np.ndarray, float]]:
    """(name, P (T,22,3) metres Y up, fps) of each climb take in the wheel."""
    out = []
    with zipfile.ZipFile(wheel) as z:
        names = sorted(
            n for n in z.namelist() if "/demo_data/climb/" in n and n.endswith(".npy") and "_joint_positions_" in n
        )
        if not names:
            raise CaptureError(f"{wheel}: no demo_data/climb/*_joint_positions_*.npy inside")
        for n in names:
            with z.open(n) as f:
                a = np.load(f, allow_pickle=False)
            if a.ndim != 3 or a.shape[1:] != (len(HOLOSOMA_JOINTS), 3):
                raise CaptureError(f"{wheel}:{n}: shape {a.shape}, expected (T, {len(HOLOSOMA_JOINTS)}, 3)")
            from .sources import bvh_to_smplx_positions

            P = bvh_to_smplx_positions(
                {name: a[:, i] for i, name in enumerate(HOLOSOMA_JOINTS)}, HOLOSOMA_TO_SMPLX, 1.0
            )
            P = np.stack([P[..., 0], P[..., 2], -P[..., 1]], -1)  # Z up -> Y up (a -90 degree turn about X)
            take = n.split("/")[-2]
            out.append((take, P, 120.0))
    return out


# -- whole sit / stand actions --------------------------------------------------------------------------

SIT_DROP = 0.1  # m: a pelvis this much below standing (and knees bent past 45 degrees) is seated (a high stool drops it 0.13-0.15 m)
STAND_BAND = 0.05  # m: within this of standing height is standing


def knee_flexion(J: np.ndarray) -> np.ndarray:
    """(N,22,3) -> (N,2) knee flexion in degrees (0 = straight), left and right."""
    return angle_deg(J[:, [4, 5]] - J[:, [1, 2]], J[:, [7, 8]] - J[:, [4, 5]])


def sit_actions(
    X: torch.Tensor,
    body: BodyModel,
    before: float = 1.5,
    held: float = 3.5,
    rise_from: float = 2.5,
    after: float = 2.0,
    min_frames: int = 40,
) -> list[tuple[int, int, str, float]]:
    """Whole sit-downs and stand-ups in a capture X (N,135) at 20 fps: (start, stop, "sit",
    "stand" or "sitstand", seated pelvis height m). A sit-down runs from ``before`` s of standing
    to ``held`` s seated; a stand-up from ``rise_from`` s seated to ``after`` s standing (each as
    far as the capture's seated spell and standing reach); "sitstand" from the sit-down's start to
    the stand-up's end. Seated:
    the pelvis ``SIT_DROP`` below standing (its 90th percentile) with the knees bent past 45°."""
    with torch.no_grad():
        J = joint_positions(X, body).numpy()
    h = J[:, 0, 1]
    stand = float(np.percentile(h, 90))
    seated = (h < stand - SIT_DROP) & (knee_flexion(J).mean(1) > 45)
    standing = h > stand - STAND_BAND
    out = []
    edges = np.flatnonzero(np.diff(seated.astype(int)))
    spells, start = [], 0 if seated[0] else None
    for e in edges:
        if seated[e + 1]:
            start = e + 1
        elif start is not None:
            spells.append((start, e + 1))
            start = None
    if start is not None:
        spells.append((start, len(h)))
    b, k, r, z_after = int(before * FPS), int(held * FPS), int(rise_from * FPS), int(after * FPS)
    for s0, s1 in spells:
        if s1 - s0 < FPS // 2:
            continue
        seat = float(np.median(h[s0:s1]))
        low = np.flatnonzero(h[s0:s1] < seat + 0.05)  # settled on the seat: from the sit-down's end to the rise
        settled = (s0 + int(low[0]), s0 + int(low[-1]) + 1) if len(low) else (s0, s1)
        up = np.flatnonzero(standing[:s0])
        if len(up):  # the sit-down: from standing before it to `held` s seated, ending before the rise
            a, z = max(0, up[-1] - b), min(settled[1], s0 + k)
            if z - a >= min_frames:
                out.append((int(a), int(z), "sit", seat))
        later = np.flatnonzero(standing[s1:])
        if len(later):  # the stand-up: from seated to standing after it
            a, z = max(settled[0], s1 - r), min(len(h), s1 + later[0] + z_after)
            if z - a >= min_frames:
                out.append((int(a), int(z), "stand", seat))
            if len(up):  # and the whole: standing, sitting, standing again
                out.append((int(max(0, up[-1] - b)), int(z), "sitstand", seat))
    return out


CLIMB_RISE = 0.25  # m the pelvis rises (or falls) from one standing level to the next in a climb up (down)


def climb_actions(
    X: torch.Tensor,
    body: BodyModel,
    before: float = 0.5,
    after: float = 1.0,
    longest: float = 6.0,
    min_frames: int = 40,
) -> list[tuple[int, int, str, float]]:
    """Whole climbs in a capture X (N,135) at 20 fps: (start, stop, "up" or "down", the height
    climbed in m). A climb runs from ``before`` s ahead of the last moment the pelvis holds its
    level (its height over 0.5 s within 4 cm) to ``after`` s past the first moment it holds a level
    ``CLIMB_RISE`` higher (lower), at most ``longest`` s between them; climbs do not overlap."""
    from scipy.ndimage import uniform_filter1d

    with torch.no_grad():
        J = joint_positions(X, body).numpy()
    h = uniform_filter1d(J[:, 0, 1], size=5, mode="nearest")
    w = FPS // 2
    steady = np.array([np.ptp(h[max(0, i - w // 2) : i + w // 2 + 1]) < 0.04 for i in range(len(h))])
    out, i, n = [], 0, len(h)
    while i < n:
        if not steady[i]:
            i += 1
            continue
        j = i + 1
        found = None
        while j < min(n, i + int(longest * FPS)):
            if steady[j] and abs(h[j] - h[i]) > CLIMB_RISE:
                found = j
                break
            if steady[j] and abs(h[j] - h[i]) < 0.04:  # still on the same level: start from here
                i = j
            j += 1
        if found is None:
            i += 1
            continue
        a, z = max(0, i - int(before * FPS)), min(n, found + int(after * FPS))
        if z - a >= min_frames:
            out.append((int(a), int(z), "up" if h[found] > h[i] else "down", float(abs(h[found] - h[i]))))
        i = z
    return out


CLIMB_TEXTS = {
    "up": [
        "a person climbs onto a box",
        "someone climbs up onto a platform",
        "a person steps up onto something high",
        "a person climbs up",
    ],
    "down": [
        "a person climbs down from a box",
        "someone gets down from a platform",
        "a person steps down",
        "a person climbs down",
    ],
}


SIT_TEXTS = {
    "sitstand": [
        "a person sits down and stands up again",
        "someone sits on a chair for a while and gets up",
        "a person sits down, then stands up",
    ],
    "sit": [
        "a person sits down",
        "a person sits down on a chair",
        "someone sits down on a stool",
        "a person takes a seat",
    ],
    "stand": [
        "a person stands up",
        "a person stands up from a chair",
        "someone gets up from a stool",
        "a person rises from the seat",
    ],
}
HIGH_SEAT = 0.65  # m of seated pelvis height: above it the seat is a high stool


def sit_texts(kind: str, seat_pelvis: float) -> list[str]:
    """Captions of a whole sit-down / stand-up; a high stool is said."""
    if seat_pelvis > HIGH_SEAT:
        return {
            "sit": ["a person sits down on a high stool", "someone perches on a tall stool", "a person sits down"],
            "stand": [
                "a person gets down from a high stool",
                "someone stands up from a tall stool",
                "a person stands up",
            ],
            "sitstand": [
                "a person sits on a high stool and gets down again",
                "someone perches on a tall stool and stands up",
                "a person sits down and stands up again",
            ],
        }[kind]
    return list(SIT_TEXTS[kind])


# -- activity of a caption ---------------------------------------------------------------------------------

ACTIVITIES = ("walk", "turn", "run", "sit", "stand", "climb", "jump", "other")


def activity_of(texts: list[str]) -> str:
    """The activity a segment's captions name (for balancing and per-activity evaluation)."""
    t = " ".join(texts).lower()
    for act, words in (
        ("sit", ("sits", "sit down", "takes a seat", "perches")),  # "sits down and stands up" too
        ("stand", ("stands up", "gets up", "rises", "gets down from a high")),
        ("climb", ("climbs", "steps up", "steps down", "gets down")),
        ("jump", ("jumps", "leaps", "hops")),
        ("turn", ("turns", "veers", "spins")),
        ("run", ("runs", "jogs", "running")),
        ("walk", ("walks", "wanders", "strolls", "walking", "shuffles")),
    ):
        if any(w in t for w in words):
            return act
    return "other"
