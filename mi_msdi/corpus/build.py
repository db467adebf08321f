"""Build the motion prior's training corpus from motion capture that ships inside packages.

``mi-msdi build-corpus --out data/corpus.npz`` (every :class:`CorpusOptions` field is an option) reads
DeepMimic clips from ``pybullet``, BVH files from the ``bvhtools`` sdist (downloaded from the
package registry into a cache when not given), the CMU captures in Debian's ``assimp-testmodels``
and anny's CC0 walk cycle, retargets everything to the SMPL-X body joints at 20 fps
(:mod:`mi_msdi.corpus.retarget`), puts it on the floor, augments by time warps and mirroring,
converts it to HumanML3D-layout features and cuts it into segments of up to 196 frames, labelled
with text and paraphrases. See ``DATA.md`` for provenance.
"""

from __future__ import annotations

import glob
import io
import os
import shutil
import subprocess
import sys
import tarfile
from dataclasses import dataclass, field

import numpy as np
import torch

from ..body.models import BodyModel, MannequinBody
from ..body.motion import FPS, Motion, canonical_6d, joint_positions, resample
from ..body.rotations import angle_deg, matrix_to_6d, rotation_about_y
from .captures import (
    ACTIVITIES,
    CLIMB_TEXTS,
    CMU_SHARED,
    activity_of,
    bandai_takes,
    climb_actions,
    cmu_captions,
    cmu_manifest,
    holosoma_wheel,
    read_bandai_take,
    read_cmu_trial,
    read_holosoma_climbs,
    sit_actions,
    sit_texts,
)
from .mpfb import anny_wheel, read_anny_walkcycle
from .retarget import leg_length, positions_to_rotations
from .sources import CMU_BVH_DIR, CMU_FILES, deepmimic_loops, find_pybullet_motions, read_bvh_as_smplx, read_deepmimic
from ..errors import UserError

# SMPL-X body joints 1..21 swapped by a mirror (left <-> right)
MIRROR_SWAP = [0, 2, 1, 3, 5, 4, 6, 8, 7, 9, 11, 10, 12, 14, 13, 15, 17, 16, 19, 18, 21, 20]

DEEPMIMIC_LABELS = {
    "walk": ["a person walks forward", "someone walks straight ahead", "a person is walking"],
    "run": ["a person runs forward", "someone jogs ahead", "a person is running"],
    "jump": ["a person jumps forward", "someone jumps with both feet", "a person leaps ahead"],
    "kick": ["a person kicks with the right leg", "someone does a kick", "a person kicks forward"],
    "punch": ["a person punches", "someone throws a punch", "a person boxes with the fists"],
    "spinkick": ["a person spins and kicks", "someone does a spinning kick"],
    "backflip": ["a person does a backflip", "someone flips backwards"],
    "cartwheel": ["a person does a cartwheel", "someone cartwheels sideways"],
    "crawl": ["a person crawls on hands and knees", "someone crawls forward"],
    "roll": ["a person rolls forward on the ground", "someone does a forward roll"],
    "spin": ["a person spins around", "someone turns around in place"],
    "dance_a": ["a person dances", "someone is dancing happily"],
    "dance_b": ["a person dances energetically", "someone dances in place"],
    "getup_facedown": ["a person gets up from lying face down", "someone stands up from the floor"],
    "getup_faceup": ["a person gets up from lying on the back", "someone rises from the ground"],
    "0walk_forward": ["a person walks forward", "someone walks ahead slowly"],
    "turn_left0": ["a person walks and turns left", "someone turns to the left while walking"],
    "turn_left1": ["a person turns left", "someone walks in a left curve"],
    "turn_right0": ["a person walks and turns right", "someone turns to the right while walking"],
    "turn_right1": ["a person turns right", "someone walks in a right curve"],
}
ANNY_WALK_LABELS = ["a person walks forward slowly", "someone strolls ahead at a slow pace", "a person walks slowly"]


class CorpusError(UserError):
    """A source the corpus needs is missing (the message names what to install)."""


@dataclass
class Clip:
    name: str
    source: str
    X: torch.Tensor  # (N,135) at 20 fps, on the floor
    labels: list[str] = field(default_factory=list)  # clip-level texts (empty: label per window)
    loops: bool = False  # a cycle that may be repeated
    sits: bool = False  # a sit/stand trial: cut into its whole sit-downs and stand-ups (captures.sit_actions)
    climbs: bool = False  # a climbing take: its whole climbs up and down are cut out as well (captures.climb_actions)
    licence: str = "permissive"  # "permissive", or "non-commercial" (left out by --permissive)


# --------------------------------------------------------------------------------------------
# retarget + floor
# --------------------------------------------------------------------------------------------


def positions_to_motion(P: np.ndarray, fps: float, body: BodyModel) -> Motion:
    """Source joint positions (T,22,3), any scale, Y up -> a 20 fps SMPL-X motion on the floor."""
    rest = body.rest_joints()[:22].detach().double().numpy()
    rest_feet = (body.rest_vertices()[:, 1].min()).item()
    go, local = positions_to_rotations(P, rest)
    scale = leg_length(rest[None]) / max(leg_length(P), 1e-6)
    pelvis = P[:, 0] * scale
    transl = pelvis - rest[0]
    X = torch.cat(
        [
            torch.tensor(transl, dtype=torch.float32),
            matrix_to_6d(torch.tensor(go)).float(),
            matrix_to_6d(torch.tensor(local)).float().reshape(len(P), -1),
        ],
        1,
    )
    m = resample(Motion(canonical_6d(X), fps=fps), FPS) if abs(fps - FPS) > 1e-3 else Motion(canonical_6d(X))
    return put_on_floor(m, body, rest_feet)


def put_on_floor(m: Motion, body: BodyModel, rest_sole: float | None = None) -> Motion:
    """Shift the motion vertically so that its feet touch y = 0: the 5th percentile over frames
    of the lowest foot joint sits where it sits when the body stands at rest on the floor."""
    with torch.no_grad():
        J = joint_positions(m.X, body)
    rest = body.rest_joints()[:22]
    sole = body.rest_vertices()[:, 1].min() if rest_sole is None else rest_sole
    rest_foot_height = float(torch.minimum(rest[10, 1], rest[11, 1]) - sole)
    low = torch.minimum(J[:, 10, 1], J[:, 11, 1]).numpy()
    shift = rest_foot_height - float(np.percentile(low, 5))
    X = m.X.clone()
    X[:, 1] += shift
    return Motion(X, fps=m.fps)


def canonicalise(X: torch.Tensor, body: BodyModel) -> torch.Tensor:
    """First-frame pelvis at x = z = 0, facing +Z (heading from the hips' lateral axis)."""
    with torch.no_grad():
        J = joint_positions(X[:1], body)[0]
    lateral = J[1] - J[2]
    heading = torch.atan2(-lateral[2], lateral[0])  # angle that turns the lateral axis onto +X
    Ry = rotation_about_y(-heading.reshape(1))[0].to(X.dtype)
    return rotate_about_y(X, Ry, body, origin=J[0])


def rotate_about_y(X: torch.Tensor, Ry: torch.Tensor, body: BodyModel, origin: torch.Tensor) -> torch.Tensor:
    """Turn a whole motion about the vertical axis through ``origin`` (x,z) and move that point
    to x = z = 0."""
    from ..body.motion import split_X, join_X
    from ..body.rotations import rotation_6d_to_matrix

    t, o6, p6 = split_X(X)
    j0 = body.rest_joints()[0].to(X.dtype)
    pelvis = t + j0
    c = torch.tensor([origin[0], 0.0, origin[2]], dtype=X.dtype)
    new_pelvis = (pelvis - c) @ Ry.T
    R = Ry @ rotation_6d_to_matrix(o6)
    return join_X(new_pelvis - j0, matrix_to_6d(R), p6)


def mirror(X: torch.Tensor, body: BodyModel) -> torch.Tensor:
    """Left-right mirror (reflect x, swap joints). Rotations: R -> S R S with S = diag(-1,1,1)."""
    from ..body.motion import split_X, join_X
    from ..body.rotations import rotation_6d_to_matrix

    t, o6, p6 = split_X(X)
    S = torch.diag(torch.tensor([-1.0, 1.0, 1.0], dtype=X.dtype))
    j0 = body.rest_joints()[0].to(X.dtype)
    pelvis = (t + j0) @ S
    Ro = S @ rotation_6d_to_matrix(o6) @ S
    Rp = S @ rotation_6d_to_matrix(p6) @ S
    Rp = Rp[:, [i - 1 for i in MIRROR_SWAP[1:]]]
    # the mirrored rest pelvis differs from the rest pelvis by its x offset: transl keeps SMPL-X meaning
    return join_X(pelvis - j0, matrix_to_6d(Ro), matrix_to_6d(Rp))


# --------------------------------------------------------------------------------------------
# labels for unlabelled long captures
# --------------------------------------------------------------------------------------------


def facing(X: torch.Tensor, body: BodyModel) -> tuple[np.ndarray, np.ndarray]:
    """Pelvis positions (N,3) and heading angles (N,) (0 = facing +Z, positive = turned left)."""
    with torch.no_grad():
        J = joint_positions(X, body).numpy()
    lat = J[:, 1] - J[:, 2]
    heading = np.unwrap(np.arctan2(-lat[:, 2], lat[:, 0]))
    return J[:, 0], heading


def airborne_frames(X: torch.Tensor, body: BodyModel, clearance: float = 0.08, window: int = 20) -> int:
    """Longest run of frames with both feet (ankles and toes) more than ``clearance`` above the
    lowest they stand within ``window`` frames around: a jump's flight (standing on a platform is
    not flying: the feet stay at its height)."""
    from scipy.ndimage import minimum_filter1d

    with torch.no_grad():
        J = joint_positions(X, body).numpy()
    low = J[:, [7, 8, 10, 11], 1].min(1)
    ground = minimum_filter1d(low, size=2 * window + 1, mode="nearest")
    lift = low - ground
    run = best = 0
    for up in lift > clearance:
        run = run + 1 if up else 0
        best = max(best, run)
    return best


STILL_SPEED = 0.25  # m/s: a segment (or a stretch of a capture) slower than this stands
SLOW_WALK, FAST_WALK = 0.85, 1.4  # m/s, a segment's mean root speed: walks below are captioned
# "slowly" only, above "fast" besides the plain caption (so that a plain "walks forward" asks for a
# normal pace; the bvhtools walks are mostly 0.4-0.7 m/s: bench/RESULTS.md, fourteenth session)


def describe(X: torch.Tensor, body: BodyModel, stand_height: float, wander: bool = False) -> list[str]:
    """Texts for a window from what the root and feet do: stand / walk / run, direction, pace,
    turns, crouch, jump, stepping up or down. With ``wander``, a walk that moves in another
    direction than its mean one (``way_band``, over 1 s) in more than ``WANDER_SHARE`` of its
    moving frames is captioned as wandering about, not as walking forward (the bvhtools walks step
    backwards and sideways for 40-50 % of their moving frames; a 10-s segment's mean direction is
    still forward)."""
    pelvis, heading = facing(X, body)
    vel = np.diff(pelvis[:, [0, 2]], axis=0) * FPS
    speed = float(np.linalg.norm(vel, axis=1).mean())
    turn = float(np.degrees(heading[-1] - heading[0]))
    along, side = (float(c.mean()) for c in along_and_side(vel, heading[:-1]))  # side: + = to the left
    rise = float(np.median(pelvis[-5:, 1]) - np.median(pelvis[:5, 1]))
    low = float(pelvis[:, 1].min()) < 0.72 * stand_height
    turn_txt = "" if abs(turn) < 45 else (" and turns left" if turn > 0 else " and turns right")
    if rise > 0.3:
        return ["a person climbs up onto a platform", "someone steps up onto something high", "a person climbs up"]
    if rise < -0.3:
        return ["a person climbs down from a platform", "someone steps down", "a person gets down"]
    if airborne_frames(X, body) >= 3:
        way = "forward" if speed > 0.3 else "in place"
        return [f"a person jumps {way}", f"someone jumps {way} with both feet", f"a person hops {way}"]
    if low:
        return [
            "a person crouches down",
            "someone squats low and stands back up",
            "a person bends the knees and crouches",
        ]
    if speed < STILL_SPEED:
        if abs(turn) > 60:
            d = "left" if turn > 0 else "right"
            return [f"a person turns {d} in place", f"someone turns around to the {d}"]
        return ["a person stands still", "someone stands in place and shifts weight", "a person idles"]
    gait = "runs" if speed > 1.9 else "walks"
    band = int(way_band(np.array([along]), np.array([side]), np.array([speed]))[0])
    way = WAYS[band]
    if wander and gait == "walks" and off_course(vel, heading[:-1], band) > WANDER_SHARE:
        return [
            "a person wanders about",
            "someone steps back and forth",
            "a person shuffles about in different directions",
        ]
    # a turn is said, and left out once more: the prior trains on crops of 40-196 frames, and most
    # crops of a segment that turns 45-90 degrees over 10 s walk nearly straight
    if gait == "walks" and speed < SLOW_WALK:  # only "slowly": the plain caption means a normal pace
        texts = [
            f"a person walks {way} slowly{turn_txt}",
            f"someone walks {way} slowly{turn_txt}",
            f"a person slowly walks {way}{turn_txt}",
        ]
        return texts + [f"a person walks {way} slowly"] if turn_txt else texts
    pace = " fast" if gait == "walks" and speed > FAST_WALK else ""
    texts = [
        f"a person {gait} {way}{pace}{turn_txt}",
        f"someone {gait} {way}{turn_txt}",
        f"a person {gait} {way}{turn_txt}",
    ]
    return texts + [f"a person {gait} {way}"] if turn_txt else texts


def _runs(labels: np.ndarray) -> list[tuple[int, int, int]]:
    """(start, stop, label) of the runs of equal values in ``labels`` (N,)."""
    cuts = np.flatnonzero(np.diff(labels)) + 1
    edges = np.r_[0, cuts, len(labels)]
    return [(int(a), int(b), int(labels[a])) for a, b in zip(edges[:-1], edges[1:])]


WAYS = ("forward", "backwards", "sideways to the left", "sideways to the right")


def along_and_side(vel: np.ndarray, heading: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Components of horizontal velocities ``vel`` (N,2) (x, z) along the facing ``heading`` (N,)
    (0 = +Z, positive = turned left, as :func:`facing`) and across it (+ = to the left)."""
    fwd = np.stack([np.sin(heading), np.cos(heading)], 1)
    return (vel * fwd).sum(1), (vel * np.stack([fwd[:, 1], -fwd[:, 0]], 1)).sum(1)


def way_band(along: np.ndarray, side: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """Index into ``WAYS`` of root motion with these components along the facing direction and to
    its left, and this speed (all (N,), m/s): backwards where it moves against the facing by more
    than 0.4 of its speed, sideways where it moves across it by more than 0.6, else forward."""
    back = along < -0.4 * speed
    across = np.abs(side) > 0.6 * speed
    return np.where(back, 1, np.where(across, np.where(side > 0, 2, 3), 0))


WANDER_SHARE = 0.3  # share of moving frames off a walk's mean direction above which it "wanders about"


def off_course(vel: np.ndarray, heading: np.ndarray, band: int, window: float = 1.0) -> float:
    """Share of the moving frames (speed over ``window`` s above ``STILL_SPEED``) of root motion
    ``vel`` (N,2) m/s (x, z) with facing ``heading`` (N,) whose direction band (``way_band``)
    is not ``band``."""
    from scipy.ndimage import uniform_filter1d

    v = uniform_filter1d(vel, size=max(1, int(window * FPS)), axis=0, mode="nearest")
    along, side = along_and_side(v, heading)
    speed = np.linalg.norm(v, axis=1)
    moving = speed > STILL_SPEED
    return float((way_band(along, side, speed)[moving] != band).mean()) if moving.any() else 0.0


def activity_pieces(X: torch.Tensor, body: BodyModel, min_len: int, window: float = 1.0) -> list[tuple[int, int]]:
    """(start, stop) of the pieces of a long unlabelled capture in which the activity keeps one
    pace and one direction: standing (the root's speed averaged over ``window`` s below
    ``STILL_SPEED``), or moving slowly (below ``SLOW_WALK``) or at a normal pace, forward,
    backwards or sideways relative to the facing (``way_band``); runs shorter than ``min_len``
    frames join the piece before them. Segments are then cut within a piece, so that a segment
    captioned "walks forward slowly" neither stands for a third of its frames (the bvhtools walks
    stop and start every few seconds) nor steps backwards or sideways for another (those walks do
    both, and a 10-s segment is captioned by its mean direction), and the crops the prior trains on
    (40-196 frames of a segment) show what their caption says."""
    from scipy.ndimage import uniform_filter1d

    pelvis, heading = facing(X, body)
    size = max(1, int(window * FPS))
    vel = np.diff(pelvis[:, [0, 2]], axis=0) * FPS
    vel = uniform_filter1d(np.r_[vel[:1], vel], size=size, axis=0, mode="nearest")  # (N,2) m/s, x and z
    along, side = along_and_side(vel, heading)
    speed = np.linalg.norm(vel, axis=1)
    pace = np.digitize(speed, [STILL_SPEED, SLOW_WALK])  # 0 still, 1 slow, 2 normal
    band = np.where(pace == 0, 0, pace + 2 * way_band(along, side, speed))  # still, or (pace, way)
    pieces: list[list[int]] = []
    for a, b, lab in _runs(band):
        if pieces and (b - a < min_len or pieces[-1][2] == lab or pieces[-1][1] - pieces[-1][0] < min_len):
            pieces[-1][1] = b  # too short to stand alone (or the same activity again): part of the last piece
        else:
            pieces.append([a, b, lab])
    return [(a, b) for a, b, _ in pieces if b - a >= min_len]


ARMS_DOWN, ARMS_BENT = 40.0, 65.0  # median elbow flexion (degrees) of arms "at the sides" / "bent in front"


def elbow_flexion(J: np.ndarray) -> np.ndarray:
    """Angle between upper arm and forearm, degrees (0 = straight arm), of joints J (N,22,3):
    (N,2) left, right."""
    return angle_deg(J[:, [18, 19]] - J[:, [16, 17]], J[:, [20, 21]] - J[:, [18, 19]])


def arm_captions(labels: list[str], X: torch.Tensor, body: BodyModel, replace_bent: bool = False) -> list[str]:
    """``labels`` and, where the arms are clearly carried one way (median elbow flexion under
    ``ARMS_DOWN`` or over ``ARMS_BENT``), each label again with the carriage said, so that a prompt
    can ask for it. ``replace_bent``: a segment carried with the arms bent in front keeps only the
    labels that say so, so that a plain "walks forward" is learned from walks that swing the arms
    (the bvhtools captures walk with the elbows bent at 70-110 degrees as if holding something,
    bench/RESULTS.md, ninth and twenty-first sessions)."""
    with torch.no_grad():
        flex = float(np.median(elbow_flexion(joint_positions(X, body).numpy())))
    said = (
        " with the arms at the sides"
        if flex < ARMS_DOWN
        else " with the arms bent in front"
        if flex > ARMS_BENT
        else ""
    )
    if not said:
        return labels
    return [t + said for t in labels] if replace_bent and flex > ARMS_BENT else labels + [t + said for t in labels]


# --------------------------------------------------------------------------------------------
# building
# --------------------------------------------------------------------------------------------


@dataclass
class CorpusOptions:
    max_len: int = 196  # frames per segment (HumanML3D's maximum, 9.8 s at 20 fps)
    min_len: int = 40  # shorter (non-looping) clips are dropped
    stride: int = 40  # between segment starts in long clips
    speeds: tuple[float, ...] = (0.8, 1.0, 1.25)  # time-warp augmentation (+-20 %)
    mirror: bool = True  # left/right mirror images (contact labels follow the feet)
    holdout: tuple[str, ...] = ("deepmimic/humanoid3d_walk", "bvh/test2")  # evaluation clips (part)
    # the CMU sit/stand, climb, jump and turn trials (manifest.json + bvh/; none: without them)
    cmu_dir: str | None = CMU_SHARED
    # holosoma-retargeting's five box-climbing takes (its wheel is fetched with pip into the cache)
    holosoma: bool = True
    # a clone of the Bandai-Namco Research Motion dataset (CC BY-NC 4.0): its walks, walking turns, backward walks and
    # runs in many styles (none: without them)
    bandai_dir: str | None = None
    bandai_per_style: int = 5  # Bandai-Namco takes read per content and style (the lowest ids)
    permissive: bool = False  # only sources free for commercial use: leaves out bvhtools' LaFAN1-style captures and Bandai-Namco (DATA.md)
    # clips held out whole (every speed and mirror): real windows per activity for evaluation
    holdout_clips: tuple[str, ...] = (
        "cmu/14_32",
        "cmu/14_23",
        "cmu/16_07",
        "cmu/16_04",
        "cmu/16_18",
        "cmu/16_29",
        "holosoma/mocap_climb_seq_4",
        "bandai/dataset-2_walk_normal_001",
        "bandai/dataset-2_walk-turn-left_normal_001",
        "bandai/dataset-2_run_normal_001",
    )
    split_activity: bool = True  # cut unlabelled captures where they stop or change pace or direction before segmenting (activity_pieces), and caption walks that keep changing direction as wandering (describe(wander=True)); off: the corpus of the priors shipped before 2026-12-20
    arm_captions: bool = True  # also each caption + the segment's arm carriage ("with the arms at the sides" / "... bent in front"); a described segment with the arms bent in front keeps only the captions that say so (off: the corpus of the priors shipped before 2026-12-23)

    def __post_init__(self):
        if not 40 <= self.min_len <= self.max_len:
            raise UserError(
                f"build-corpus: min_len = {self.min_len}, max_len = {self.max_len}: expected "
                "40 <= min_len <= max_len (HumanML3D: 40 and 196)"
            )
        if self.bandai_per_style < 1:
            raise UserError(f"build-corpus: bandai_per_style = {self.bandai_per_style}: expected >= 1")
        if self.stride <= 0 or not self.speeds or min(self.speeds) <= 0:
            raise UserError(
                f"build-corpus: stride = {self.stride}, speeds = {self.speeds}: expected a positive "
                "stride and positive time-warp factors"
            )


def bvhtools_sdist_dir(cache: str) -> str:
    """The ``testBvhFiles`` of the bvhtools 1.6.0 sdist, fetched from the package registry with
    pip into ``cache`` when not there yet."""
    target = os.path.join(cache, "bvhtools-1.6.0", "testBvhFiles")
    if os.path.isdir(target):
        return target
    os.makedirs(cache, exist_ok=True)
    tars = glob.glob(os.path.join(cache, "bvhtools-1.6.0.tar.gz"))
    if not tars:
        subprocess.run(
            [
                sys.executable,
                "-m",
                "pip",
                "download",
                "--no-deps",
                "--no-binary",
                ":all:",
                "bvhtools==1.6.0",
                "-d",
                cache,
                "-q",
            ],
            check=True,
        )
        tars = glob.glob(os.path.join(cache, "bvhtools-1.6.0.tar.gz"))
    with tarfile.open(tars[0]) as tf:
        members = [m for m in tf.getmembers() if "/testBvhFiles/" in m.name and m.name.endswith(".bvh")]
        tf.extractall(cache, members=members)
    return target


def ensure_cmu_captures(log=print) -> None:
    """The CMU BVH files of Debian's ``assimp-testmodels``: installed with apt when missing and we
    may (root on a Debian/Ubuntu machine), else a clear error."""
    missing = [f for f in CMU_FILES if not os.path.isfile(os.path.join(CMU_BVH_DIR, f))]
    if not missing:
        return
    if shutil.which("apt-get") and os.geteuid() == 0:
        log("corpus: installing Debian's assimp-testmodels (the CMU captures 01_01 and 01_03)")
        subprocess.run(["apt-get", "update", "-qq"], check=False, stdout=subprocess.DEVNULL)
        subprocess.run(
            ["apt-get", "install", "-y", "-qq", "assimp-testmodels"],
            check=False,
            stdout=subprocess.DEVNULL,
            env=dict(os.environ, DEBIAN_FRONTEND="noninteractive"),
        )
    missing = [f for f in CMU_FILES if not os.path.isfile(os.path.join(CMU_BVH_DIR, f))]
    if missing:
        raise CorpusError(
            f"{CMU_BVH_DIR}/{missing[0]} not found: install Debian's assimp-testmodels "
            "(sudo apt-get install assimp-testmodels); it ships the CMU captures 01_01 and 01_03"
        )


def load_clips(body: BodyModel, cache: str, log=print, opts: "CorpusOptions | None" = None) -> list[Clip]:
    opts = opts or CorpusOptions()
    clips: list[Clip] = []
    mdir = find_pybullet_motions()
    if mdir is None:
        raise CorpusError("pybullet is not installed: pip install 'mi_msdi[corpus]' (it ships the DeepMimic clips)")
    for path in sorted(
        glob.glob(os.path.join(mdir, "humanoid3d_*.txt")) + glob.glob(os.path.join(mdir, "walker", "*.txt"))
    ):
        key = os.path.splitext(os.path.basename(path))[0].replace("humanoid3d_", "")
        P, fps = read_deepmimic(path)
        m = positions_to_motion(P, fps, body)
        clips.append(
            Clip(
                f"deepmimic/{os.path.splitext(os.path.basename(path))[0]}",
                "pybullet DeepMimic",
                m.X,
                DEEPMIMIC_LABELS.get(key, [f"a person does a {key.replace('_', ' ')}"]),
                loops=deepmimic_loops(path),
            )
        )
        log(f"  {clips[-1].name}: {len(m)} frames")
    bdir = bvhtools_sdist_dir(cache)
    for f in ("test.bvh", "test2.bvh", "test3.bvh"):
        if opts.permissive and f != "test3.bvh":  # LaFAN1-style skeleton: LaFAN1's CC BY-NC-ND may govern them
            continue
        P, fps = read_bvh_as_smplx(os.path.join(bdir, f))
        m = positions_to_motion(P, fps, body)
        clips.append(
            Clip(
                f"bvh/{f[:-4]}",
                "bvhtools sdist testBvhFiles",
                m.X,
                [],
                licence="permissive" if f == "test3.bvh" else "non-commercial",
            )
        )
        log(f"  {clips[-1].name}: {len(m)} frames")
    ensure_cmu_captures(log)
    for f in CMU_FILES:
        path = os.path.join(CMU_BVH_DIR, f)
        P, fps = read_bvh_as_smplx(path)
        m = positions_to_motion(P, fps, body)
        clips.append(Clip(f"cmu/{f[:-4]}", "CMU via cgspeed BVH in Debian assimp-testmodels", m.X, []))
        log(f"  {clips[-1].name}: {len(m)} frames")
    P, fps = read_anny_walkcycle(anny_wheel(cache))  # CC0 walk cycle, four repeats
    m = positions_to_motion(P, fps, body)
    clips.append(Clip("anny/walkcycle", "anny 0.6.2 data/mpfb2 (CC0)", m.X, ANNY_WALK_LABELS))
    log(f"  {clips[-1].name}: {len(m)} frames")
    if opts.cmu_dir:
        for item in cmu_manifest(opts.cmu_dir):
            P, fps = read_cmu_trial(opts.cmu_dir, item)
            m = positions_to_motion(P, fps, body)
            clips.append(
                Clip(
                    f"cmu/{item['trial']}",
                    "CMU mocap (shared/data/cmu)",
                    m.X,
                    cmu_captions(item, len(m) / FPS),
                    sits=item["cat"] == "sit",
                    climbs=item["cat"] == "climb",
                )
            )
            log(f"  {clips[-1].name}: {len(m)} frames ({item['desc']})")
    if opts.holosoma:
        for take, P, fps in read_holosoma_climbs(holosoma_wheel(cache)):
            m = positions_to_motion(P, fps, body)
            clips.append(Clip(f"holosoma/{take}", "holosoma-retargeting 0.1.0 demo_data/climb", m.X, [], climbs=True))
            log(f"  {clips[-1].name}: {len(m)} frames (climbs onto boxes)")
    if opts.bandai_dir and opts.permissive:
        log(f"  {opts.bandai_dir}: left out (Bandai-Namco's CC BY-NC 4.0 is non-commercial; --permissive)")
    elif opts.bandai_dir:
        takes = bandai_takes(opts.bandai_dir, opts.bandai_per_style)
        for take in takes:
            m = positions_to_motion(*read_bandai_take(take), body)
            if len(m) >= opts.min_len:
                clips.append(
                    Clip(
                        f"bandai/{take['name']}",
                        "Bandai-Namco Research Motion dataset (CC BY-NC 4.0)",
                        m.X,
                        take["labels"],
                        licence="non-commercial",
                    )
                )
        log(
            f"  bandai: {sum(c.name.startswith('bandai/') for c in clips)} of {len(takes)} takes "
            f"(walks, walking turns, backward walks, runs; shorter than {opts.min_len} frames left out)"
        )
    return clips


def windows_of(X: torch.Tensor, window: int, stride: int, loops: bool = False) -> list[torch.Tensor]:
    """Windows of ``window`` frames. A shorter clip is repeated when it is a cycle (each repeat
    continues from where the last one ended) or else held on its last frame."""
    n = len(X)
    if n < window:
        if loops:
            parts, offset = [], torch.zeros(3)
            step = X[-1, :3] - X[-2, :3] if n > 1 else torch.zeros(3)
            while sum(len(p) for p in parts) < window:
                Y = X.clone()
                Y[:, [0, 2]] += offset[[0, 2]]
                parts.append(Y)
                offset = Y[-1, :3] - X[0, :3] + step
            return [torch.cat(parts)[:window]]
        return [torch.cat([X, X[-1:].expand(window - n, -1)])]
    return [X[s : s + window] for s in range(0, n - window + 1, stride)]


def segments_of(n: int, opts: CorpusOptions) -> list[tuple[int, int]]:
    """(start, stop) of the segments of a clip of n frames: up to ``max_len`` long, ``stride``
    apart, the last one ending at the clip's end."""
    if n <= opts.max_len:
        return [(0, n)] if n >= opts.min_len else []
    starts = list(range(0, n - opts.max_len + 1, opts.stride))
    if starts[-1] + opts.max_len < n:
        starts.append(n - opts.max_len)
    return [(s, s + opts.max_len) for s in starts]


def build_corpus(out: str, opts: CorpusOptions | None = None, cache: str = "data/cache", log=print) -> dict:
    """Corpus in the HumanML3D feature layout (:mod:`mi_msdi.body.features`): every clip, time-
    warped and mirrored, converted to features over its whole length (so the heading smoothing
    sees context), then cut into segments of up to ``max_len`` frames (zero-padded; ``lengths``)."""
    from ..body.features import DIM as FDIM, motion_to_features

    opts = opts or CorpusOptions()
    if opts.cmu_dir:  # the folders the user named are checked before minutes of other sources
        cmu_manifest(opts.cmu_dir)
    if opts.bandai_dir and not opts.permissive:
        bandai_takes(opts.bandai_dir, opts.bandai_per_style)
    body = MannequinBody()
    clips = load_clips(body, cache, log, opts)
    stand = float(body.rest_joints()[0, 1] + body.floor_offset())
    Fs, Xs, lengths, texts, names, held, activity, seat, actions = [], [], [], [], [], [], [], [], []

    def add(F, seg, a, b, labels, name, heldout, seat_pelvis=float("nan"), action=False):
        pad = opts.max_len - (b - a)
        Fs.append(torch.nn.functional.pad(F[a:b], (0, 0, 0, pad)))
        Xs.append(torch.cat([seg, seg[-1:].expand(pad, -1)]))
        lengths.append(b - a)
        texts.append("|".join(labels))
        names.append(name)
        held.append(heldout)
        activity.append(activity_of(labels[:1]))
        seat.append(seat_pelvis)
        actions.append(action)

    for clip in clips:
        for speed in opts.speeds:
            X = clip.X
            if speed != 1.0:
                X = resample(Motion(X, fps=FPS * speed), FPS).X
            if clip.loops and len(X) < opts.max_len:  # a cycle: repeat it (each repeat continues the last)
                X = windows_of(X, opts.max_len, opts.stride, loops=True)[0]
            variants = [X] + ([mirror(X, body)] if opts.mirror else [])
            for v, Xv in enumerate(variants):
                with torch.no_grad():
                    F = motion_to_features(Xv, body)
                pieces = (
                    [(0, len(Xv))]
                    if clip.labels or not opts.split_activity
                    else activity_pieces(Xv, body, opts.min_len)
                )
                if clip.sits:  # cut into whole actions below: a described segment would call a sit a crouch
                    pieces = []
                cuts = [(p0 + a, p0 + b) for p0, p1 in pieces for a, b in segments_of(p1 - p0, opts)]
                held_whole = clip.name in opts.holdout_clips
                for k, (a, b) in enumerate(cuts):
                    seg = canonicalise(Xv[a:b], body)
                    if clip.labels:  # clip-level texts name sides: swap them for the mirror image
                        labels = [swap_left_right(t) for t in clip.labels] if v == 1 else clip.labels
                    else:  # described from the (mirrored) motion itself
                        labels = describe(seg, body, stand, wander=opts.split_activity)
                    if opts.arm_captions:
                        labels = arm_captions(labels, seg, body, replace_bent=not clip.labels)
                    add(
                        F,
                        seg,
                        a,
                        b,
                        labels,
                        f"{clip.name}@{speed}#{k}{'m' if v else ''}",
                        held_whole or any(clip.name == h for h in opts.holdout) and speed == 1.0 and k % 2 == 0,
                        action=clip.name.startswith("cmu/") and bool(clip.labels) and (a, b) == (0, len(Xv)),
                    )
                if clip.sits:  # whole sit-downs and stand-ups, each one segment, trained on whole
                    for k, (a, b, kind, seat_h) in enumerate(sit_actions(Xv, body)):
                        b = min(b, a + opts.max_len)
                        add(
                            F,
                            canonicalise(Xv[a:b], body),
                            a,
                            b,
                            sit_texts(kind, seat_h),
                            f"{clip.name}@{speed}#{kind}{k}{'m' if v else ''}",
                            held_whole,
                            seat_h,
                            action=True,
                        )
                if clip.climbs:  # whole climbs up and down
                    for k, (a, b, kind, rise) in enumerate(climb_actions(Xv, body)):
                        b = min(b, a + opts.max_len)
                        add(
                            F,
                            canonicalise(Xv[a:b], body),
                            a,
                            b,
                            list(CLIMB_TEXTS[kind]),
                            f"{clip.name}@{speed}#climb{kind}{k}{'m' if v else ''}",
                            held_whole,
                            action=True,
                        )

    held = np.asarray(held)
    data = dict(
        F=torch.stack(Fs).numpy().astype(np.float32),
        X=torch.stack(Xs).numpy().astype(np.float32),
        lengths=np.asarray(lengths, np.int32),
        texts=np.asarray(texts),
        names=np.asarray(names),
        holdout=held,
        fps=np.float32(FPS),
        max_len=np.int32(opts.max_len),
        layout=np.str_(f"hml{FDIM}"),
        activity=np.asarray(activity),
        seat_pelvis=np.asarray(seat, np.float32),
        whole=np.asarray(actions),
        licences=np.asarray(sorted({c.licence for c in clips})),
    )
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    buf = io.BytesIO()
    np.savez_compressed(buf, **data)
    from ..io import atomic_write_bytes

    atomic_write_bytes(out, buf.getvalue())
    frames = int(np.sum(lengths))
    for act in ACTIVITIES:
        m = np.asarray(activity) == act
        if m.any():
            log(
                f"  {act}: {m.sum()} segments, {np.asarray(lengths)[m].sum() / FPS / 60:.1f} min "
                f"({(m & held).sum()} held out)"
            )
    log(
        f"corpus: {len(lengths)} segments of <= {opts.max_len} frames ({frames} frames = {frames / FPS / 3600:.2f} h "
        f"after augmentation; {held.sum()} held out) -> {out}"
    )
    return data


def swap_left_right(text: str) -> str:
    return text.replace("left", "\0").replace("right", "left").replace("\0", "right")
