"""Cameras, and how they frame a motion.

Every view is a pinhole looking at a target from a direction (azimuth, elevation). How far away it
sits and how wide it sees is *fitted* to the scene, the way a camera operator frames a shot:

1. **Everything stays in frame.** For a field of view, the camera comes as close as it can while
   every point of the scene (the human over the whole motion, the objects) projects inside the
   frame with a margin (:func:`tight_distance`): a view along a long walk comes closer than one
   across it, instead of all backing off to the bounding sphere.
2. **The human is the subject.** Given the human at the first frame, a view in which it would fill
   less than ``FILL[0]`` of the frame height takes a longer lens: it backs off and narrows its
   field of view until the human fills ``ZOOM_TO`` (a walk seen end-on, the human starting at the
   far end, flattens: near and far end differ less in size); one in which it
   would fill more than ``FILL[1]`` (a motion in place) backs off (:func:`fit_distance_and_fov`).

Film: ``width`` x ``height`` pixels, the field of view along x. The default film is 16:9
(``ASPECT``): a walk runs across the frame, so a wide film holds it with the human large; on a
square film a 5 m walk seen from the side leaves the 1.8 m human at ~30 % of the frame height.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FOV = 40.0  # degrees along x: the default lens (about a 50 mm lens on 35 mm film)
ASPECT = 16 / 9  # default film width / height
PREVIEW_SPP = 4  # samples per pixel of the preview views (generate, demo, a renderer's cameras)
FILL = (0.4, 0.7)  # share of the frame height the human should fill at the first frame
ZOOM_TO = 0.45  # a view whose human fills less than FILL[0] takes the widest lens that reaches this
MARGIN = 1.1  # the frame holds every point with this margin
ELEVATION = 15.0  # degrees above the horizon of the default views
LONGEST_LENS = 3.0  # the narrowest field of view a fitted view takes is FOV / LONGEST_LENS


@dataclass
class Camera:
    """A pinhole camera (Y up)."""

    origin: tuple[float, float, float]
    target: tuple[float, float, float]
    fov: float = FOV  # degrees, along x
    width: int = 256
    height: int = 256
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)

    def to_dict(self, spp: int = PREVIEW_SPP, pixel_format: str = "rgb") -> dict:
        from .._mitsuba import mi  # framing needs no Mitsuba; the camera it makes does

        return {
            "type": "perspective",
            "fov": float(self.fov),
            "fov_axis": "x",
            "to_world": mi.ScalarTransform4f().look_at(
                origin=list(map(float, self.origin)), target=list(map(float, self.target)), up=list(map(float, self.up))
            ),
            "sampler": {"type": "independent", "sample_count": int(spp)},
            "film": {
                "type": "hdrfilm",
                "width": int(self.width),
                "height": int(self.height),
                "pixel_format": pixel_format,
                "rfilter": {"type": "box"},
            },
        }

    def project(self, points: np.ndarray) -> np.ndarray:
        """(N,3) world points -> (N,2) image-plane coordinates in units of the half frame width
        and height: inside the frame where both are in [-1, 1] (points behind the camera: inf)."""
        o = np.asarray(self.origin, np.float64)
        right, up, back = view_basis(o - np.asarray(self.target, np.float64))
        rel = np.asarray(points, np.float64).reshape(-1, 3) - o
        depth = -(rel @ back)
        tx = np.tan(np.radians(self.fov) / 2)
        ty = tx * self.height / self.width
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = np.stack([(rel @ right) / depth / tx, (rel @ up) / depth / ty], -1)
        xy[depth <= 0] = np.inf
        return xy

    def fill(self, points: np.ndarray) -> float:
        """Share of the frame height that the points' projection spans."""
        y = self.project(points)[:, 1]
        return float((y.max() - y.min()) / 2)


def film_size(res: int, aspect: float = ASPECT) -> tuple[int, int]:
    """(width, height) of a film ``res`` pixels wide with width / height = ``aspect`` (even height,
    as video encoders need)."""
    return int(res), max(2, 2 * round(res / aspect / 2))


def parse_aspect(text: str) -> float:
    """'16:9', '1:1' or a number -> width / height; ValueError names --aspect."""
    try:
        parts = [float(p) for p in str(text).split(":")]
        value = parts[0] / parts[1] if len(parts) == 2 else parts[0] if len(parts) == 1 else float("nan")
    except (ValueError, ZeroDivisionError):
        value = float("nan")
    if not (np.isfinite(value) and 0.2 <= value <= 5.0):
        raise ValueError(f"--aspect {text!r}: give width:height, e.g. 16:9 or 1:1 (a ratio from 0.2 to 5)")
    return value


def direction(azimuth_deg: float, elevation_deg: float = ELEVATION) -> np.ndarray:
    """Unit vector from the target toward the camera; azimuth 0 looks along -Z from +Z (at the
    front of a body facing +Z), 90 from +X."""
    a, e = np.radians(azimuth_deg), np.radians(elevation_deg)
    return np.array([np.cos(e) * np.sin(a), np.sin(e), np.cos(e) * np.cos(a)])


def view_basis(back: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Right, up and back (toward the camera) unit vectors of a Y-up look-at frame."""
    back = np.asarray(back, np.float64) / np.linalg.norm(back)
    right = np.cross([0.0, 1.0, 0.0], back)
    right /= np.linalg.norm(right)
    return right, np.cross(back, right), back


def tight_distance(
    points: np.ndarray,
    center: np.ndarray,
    back: np.ndarray,
    fov: float,
    width: int,
    height: int,
    margin: float = MARGIN,
) -> float:
    """The smallest distance from ``center`` along ``back`` at which a camera looking at ``center``
    sees every point inside its frame with ``margin``: |x| / (D − z) ≤ tx and |y| / (D − z) ≤ ty."""
    right, up, back = view_basis(back)
    rel = np.asarray(points, np.float64).reshape(-1, 3) - center
    tx = np.tan(np.radians(fov) / 2) / margin
    ty = tx * height / width
    return float(np.max(rel @ back + np.maximum(np.abs(rel @ right) / tx, np.abs(rel @ up) / ty))) + 1e-3


def fit_distance_and_fov(
    points: np.ndarray,
    center: np.ndarray,
    backs: list[np.ndarray],
    subject: np.ndarray | None,
    width: int,
    height: int,
    fov: float = FOV,
    margin: float = MARGIN,
    fill: tuple[float, float] = FILL,
) -> tuple[float, float]:
    """Distance and field of view for cameras at ``center + distance * backs[i]`` (one distance for
    all, e.g. a turntable's ring) that keep every point in frame, with the ``subject`` seen from
    ``backs[0]`` filling ``fill`` of the frame height if it can: the widest lens from ``fov`` down to
    ``fov / LONGEST_LENS`` that reaches ``ZOOM_TO`` if ``fill[0]`` is not met at ``fov`` (else the one
    with the largest share), then backed off to ``fill[1]``."""
    center = np.asarray(center, np.float64)

    def distance(f):
        return max(tight_distance(points, center, b, f, width, height, margin) for b in backs)

    def share(d, f):
        cam = Camera(tuple(center + d * view_basis(backs[0])[2]), tuple(center), fov=f, width=width, height=height)
        return cam.fill(subject)

    d = distance(fov)
    if subject is None:
        return d, fov
    tried = []  # (share, distance, fov), widest lens first
    for f in np.linspace(fov, fov / LONGEST_LENS, 25):
        dist = d if f == fov else distance(f)
        tried.append((share(dist, f), dist, f))
        if tried[-1][0] >= (fill[0] if f == fov else ZOOM_TO):
            break
    # the widest lens that reaches ZOOM_TO, else the widest within 0.01 of the best share (a
    # longer lens that gains nothing only flattens the picture)
    top = max(t[0] for t in tried)
    s, d, f = tried[0] if tried[0][0] >= fill[0] else next(t for t in tried if t[0] >= min(ZOOM_TO, top - 0.01))
    if s > fill[1]:  # too close: back off until the subject fills fill[1] (the share falls with distance)
        lo, hi = d, 2 * d
        while share(hi, f) > fill[1]:
            hi *= 2
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if share(mid, f) > fill[1] else (lo, mid)
        d = hi
    return d, float(f)


def framing_cameras(
    points: np.ndarray,
    subject: np.ndarray | None = None,
    width: int = 256,
    height: int = 144,
    azimuths_deg=(0, 90, 180, 270),
    elevation_deg: float = ELEVATION,
    fov: float = FOV,
    margin: float = MARGIN,
    fill: tuple[float, float] = FILL,
) -> list[Camera]:
    """The default views: one camera per azimuth looking at the points' bounding-box centre, each
    fitted on its own (:func:`fit_distance_and_fov`)."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    center = 0.5 * (pts.min(0) + pts.max(0))
    cams = []
    for az in azimuths_deg:
        back = direction(az, elevation_deg)
        d, f = fit_distance_and_fov(pts, center, [back], subject, width, height, fov, margin, fill)
        cams.append(Camera(tuple(center + d * back), tuple(center), fov=f, width=width, height=height))
    return cams


def turntable_cameras(
    points: np.ndarray,
    count: int,
    subject: np.ndarray | None = None,
    width: int = 256,
    height: int = 144,
    elevation_deg: float = ELEVATION,
    fov: float = FOV,
) -> list[Camera]:
    """``count`` cameras on one circle around the points' bounding-box centre, starting at azimuth
    0; the radius and lens fitted so the scene stays in frame all round (checked every 15°) and the
    subject fills the first view."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    center = 0.5 * (pts.min(0) + pts.max(0))
    ring = [direction(a, elevation_deg) for a in range(0, 360, 15)]
    d, f = fit_distance_and_fov(pts, center, ring, subject, width, height, fov)
    return [
        Camera(
            tuple(center + d * direction(360.0 * k / max(1, count), elevation_deg)),
            tuple(center),
            fov=f,
            width=width,
            height=height,
        )
        for k in range(count)
    ]


def follow_cameras(
    pelvis: np.ndarray,
    subject: np.ndarray,
    width: int = 256,
    height: int = 144,
    offset=(2.2, 0.8, -3.0),
    fov: float = 45.0,
    fill: float = sum(FILL) / 2,
) -> list[Camera]:
    """One camera per frame behind-left of the root (direction ``offset``), looking at a point
    0.2 m below it, at the distance where the subject (the human at the first frame) fills ``fill``
    of the frame height."""
    pelvis = np.asarray(pelvis, np.float64).reshape(-1, 3)
    back = np.asarray(offset, np.float64) / np.linalg.norm(offset)
    below = np.array([0.0, 0.2, 0.0])

    def cam(p, d):
        return Camera(tuple(p + d * back), tuple(p - below), fov=fov, width=width, height=height)

    lo, hi = 0.5, 50.0  # the share falls with the distance
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if cam(pelvis[0], mid).fill(subject) > fill else (lo, mid)
    return [cam(p, hi) for p in pelvis]
