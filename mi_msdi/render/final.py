"""Physically-based final renders of a generated run (``mi-msdi render RUN_DIR --final``).

The human's Gaussians are *lit* (``gaussian_lit``: colour as albedo, direct light from every
emitter with shadows through the Gaussians' transmittance, environment light), objects and the
floor have Mitsuba BSDFs, and the studio has a key and a fill area light and a sky. Cameras: the
4 default views, a turntable, or a follow camera that tracks the root, framed so that the human
fills 40-70 % of the frame height at the first frame (``cameras.py``; ``cameras.json`` records
every camera and that share). Film 16:9 by default (``aspect``). Output per camera: EXR
frames (linear Rec.709, RGB + alpha + depth + the human's matte, ``CHANNELS``), PNG frames and an MP4 through a view transform
(plain sRGB or filmic), with exposure control. Motion blur (``shutter`` > 0): each frame
averages ``blur_samples`` renders of the human posed at times spread over the shutter interval
(centred on the frame, as a fraction of the frame interval; 0.5 is a film camera's 180° shutter),
each with ``spp / blur_samples`` samples, so the cost per frame is unchanged.
"""

from __future__ import annotations

import glob
import json
import os
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch


from ..config import bounded, check_ranges
from .._mitsuba import mi
from ..assets.gaussians import GaussianCloud
from ..assets.human import GaussianHuman
from ..body.models import load_body
from ..body.motion import interpolate, load_motion
from ..io import atomic_write_bytes, read_json
from ..progress import progress
from .cameras import ASPECT, Camera, film_size, follow_cameras, framing_cameras, turntable_cameras
from .convert import cloud_arrays, ellipsoids_dict
from .images import write_exr, write_png, write_video
from ..errors import UserError

CAMERAS = ("default", "turntable", "follow")
CHANNELS = ("R", "G", "B", "A", "depth", "matte")  # the EXRs: linear RGB, alpha (1 on the floor), depth (m),
# the human's matte (1 - the transmittance of its Gaussians: to composite it over another background)


VIEWS = ("srgb", "filmic")


@dataclass
class FinalOptions:
    run: str  # the run folder, written by `mi-msdi generate`
    out: str | None = None  # output folder (none: RUN/final)
    spp: int = bounded(64, ge=1, le=65536)  # samples per pixel
    res: int = bounded(384, ge=8, le=8192)  # film width in pixels
    aspect: float = ASPECT  # film width / height
    # the 4 default views, a turntable, or a camera following the root: default, turntable or follow
    camera: Literal["default", "turntable", "follow"] = "default"
    view: str = "filmic"  # view transform of the PNGs and MP4: srgb or filmic
    exposure: float = bounded(0.0, ge=-20, le=20)  # exposure in stops
    frames: str = "all"  # 'all' or START:STOP:STEP
    count: int = bounded(30000, ge=1, le=1_000_000)  # Gaussians of the procedural human
    human_ply: str | None = None  # a canonical-pose 3DGS human PLY (none: the run's own, from its config.yaml)
    smplx: str | None = None  # SMPL-X model file/folder (none: the run's own, from its config.yaml)
    spectral: bool = False  # render in llvm_ad_spectral (RGB albedos upsampled to spectra)
    # motion blur: open shutter as a fraction of the frame interval, e.g. 0.5 (0: off)
    shutter: float = bounded(0.0, ge=0, le=1)
    blur_samples: int = bounded(8, ge=1, le=1024)  # time samples per frame when shutter > 0
    denoise: bool = True  # Intel Open Image Denoise guided by albedo and normal (extra "denoise"; not with spectral); the noisy EXR is kept as NNNN_noisy.exr
    env: str | None = None  # a lat-long HDR environment map (EXR/HDR) lights the scene (none: the studio's sky)
    progress: bool = True  # progress bars

    def __post_init__(self):
        parse_frames(self.frames)  # ValueError naming --frames
        check_ranges(self)
        checks = [
            (self.camera in CAMERAS, f"--camera {self.camera!r}: expected one of {', '.join(CAMERAS)}"),
            (self.view in VIEWS, f"--view {self.view!r}: expected srgb or filmic"),
        ]
        for ok, message in checks:
            if not ok:
                raise UserError(message)


def run_assets(run: str) -> dict:
    """The body and human a run was generated with (``smplx``, ``human_ply`` of its
    ``config.yaml``; none for the embedded ones or a run without the file)."""
    from ..config import read_yaml

    path = os.path.join(run, "config.yaml")
    if not os.path.isfile(path):
        return {}
    cfg = read_yaml(path) or {}
    return {k: cfg.get(k) for k in ("smplx", "human_ply") if isinstance(cfg, dict) and cfg.get(k)}


def studio(asset_dir: str, center=(0.0, 0.9, 0.0), radius: float = 2.0, env: str | None = None) -> dict:
    """Floor, object meshes found in ``asset_dir``, key + fill area lights and a sky, laid out
    around the scene's bounding sphere (``center``, ``radius``): the lights hang 4 radii above it,
    outside the view of every default, turntable and follow camera (those look at most ~35° up),
    sized and bright in proportion so that the light on the scene does not depend on its size;
    the floor reaches 40 radii (at least 200 m), past the top edge of the fitted views, so no edge
    shows. ``env``: a lat-long HDR map
    (Mitsuba's ``envmap``, Y up) lights and backs the scene instead of the constant sky."""
    from ..assets.objects import FURNITURE

    c = np.asarray(center, np.float64)
    R = max(float(radius), 0.5)
    shapes = {}
    for path in sorted(glob.glob(os.path.join(asset_dir, "*.ply"))):
        name = os.path.splitext(os.path.basename(path))[0]
        col = FURNITURE.get(name, (None, (0.6, 0.6, 0.6)))[1]
        shapes[name] = {
            "type": "ply",
            "filename": path,
            "face_normals": True,
            "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": list(col)}},
        }
    shapes["floor"] = {
        "type": "rectangle",
        "to_world": mi.ScalarTransform4f()
        .translate([float(c[0]), 0.0, float(c[2])])
        .rotate([1, 0, 0], -90)
        .scale(max(40.0 * R, 200.0)),
        "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.5, 0.5, 0.52]}},
    }
    target = [float(c[0]), float(c[1]), float(c[2])]

    def panel(offset, size):
        o = (c + np.asarray(offset) * R).tolist()
        return mi.ScalarTransform4f().look_at(origin=o, target=target, up=[0, 0, 1]).scale(size * R)

    shapes["key"] = {
        "type": "rectangle",
        "to_world": panel([1.2, 4.0, 1.6], 0.9),
        "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [14.0, 13.2, 12.4]}},
    }
    shapes["fill"] = {
        "type": "rectangle",
        "to_world": panel([-1.8, 4.0, -0.6], 0.9),
        "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [3.6, 4.0, 4.7]}},
    }
    if env is not None:
        if not os.path.isfile(env):
            raise FileNotFoundError(f"--env {env}: environment map not found (give a lat-long .exr or .hdr)")
        shapes["sky"] = {"type": "envmap", "filename": os.path.abspath(env)}
    else:
        shapes["sky"] = {"type": "constant", "radiance": {"type": "rgb", "value": [0.25, 0.3, 0.38]}}
    return shapes


def _require_denoiser() -> None:
    try:
        import pyoidn  # noqa: F401
    except ImportError:
        raise UserError(
            "--denoise needs Intel Open Image Denoise: pip install 'mi_msdi[denoise]' (the pyoidn "
            "wheel bundles OIDN), or render with --no-denoise"
        ) from None


def denoised(img: np.ndarray) -> np.ndarray:
    """RGB + alpha + depth + albedo(3) + normal(3) + matte (H,W,12) from
    ``gaussian_lit(aovs, aux, matte)`` -> (H,W,6) in the layout of ``CHANNELS``: RGB denoised by
    OIDN's RT filter (HDR, albedo and normal as guides), alpha, depth and matte as rendered."""
    import pyoidn

    rgb = np.ascontiguousarray(np.maximum(img[..., :3], 0.0), np.float32)
    albedo = np.ascontiguousarray(np.clip(img[..., 5:8], 0.0, 1.0), np.float32)
    normal = np.ascontiguousarray(np.clip(img[..., 8:11], -1.0, 1.0), np.float32)
    out = pyoidn.denoise(rgb, albedo, normal, hdr=True)
    return np.concatenate([np.asarray(out, np.float32), img[..., 3:5], img[..., -1:]], -1)


def cameras_for(
    kind: str,
    pelvis: np.ndarray,
    scene_points: np.ndarray,
    subject: np.ndarray,
    frames: list[int],
    width: int,
    height: int,
) -> list[list[Camera]]:
    """Per frame, the cameras to render: the 4 default views, one turntable view or one follow view,
    each framed on ``scene_points`` with ``subject`` (the human at the first frame) filling 40-70 %
    of the frame height (``cameras.py``)."""
    if kind not in CAMERAS:
        raise UserError(f"unknown camera {kind!r}; choose one of {CAMERAS}")
    if kind == "default":
        base = framing_cameras(scene_points, subject, width, height)
        return [base for _ in frames]
    if kind == "turntable":
        return [[c] for c in turntable_cameras(scene_points, len(frames), subject, width, height)]
    return [[c] for c in follow_cameras(pelvis[frames], subject, width, height)]


def _camera_record(cams: list[list[Camera]], frames: list[int], means: torch.Tensor) -> dict:
    """What ``cameras.json`` holds: per rendered frame and view the camera (origin, target, fov
    along x in degrees, film size) and the share of the frame height the human fills."""
    return {
        "frames": [
            {
                "frame": f,
                "views": [
                    {
                        "origin": list(c.origin),
                        "target": list(c.target),
                        "fov": c.fov,
                        "width": c.width,
                        "height": c.height,
                        "human_fill": round(c.fill(means[k].numpy()), 4),
                    }
                    for c in cams[k]
                ],
            }
            for k, f in enumerate(frames)
        ]
    }


def parse_frames(spec: str) -> slice:
    """'all' or 'START:STOP:STEP' (Python slice syntax, parts optional) -> slice; ValueError names
    --frames and the expected form."""
    if spec == "all":
        return slice(None)
    parts = spec.split(":")
    try:
        if len(parts) > 3 or (len(parts) == 1 and not parts[0]):
            raise ValueError
        vals = [int(p) if p.strip() else None for p in parts]
    except ValueError:
        raise UserError(f"--frames {spec!r}: expected 'all' or START:STOP:STEP with integers, e.g. 0:120:2") from None
    if len(vals) == 1:
        vals = [vals[0], vals[0] + 1 if vals[0] != -1 else None]
    if len(vals) == 3 and vals[2] is not None and vals[2] <= 0:
        raise UserError(f"--frames {spec!r}: the step must be a positive integer")
    return slice(*vals)


def _frames(spec: str, n: int) -> list[int]:
    return list(range(n))[parse_frames(spec)]


def render_final(o: FinalOptions, log=print) -> str:
    if not o.spectral:
        return _render_final(o, log)
    import mi_msdi

    before = mi.variant()
    mi_msdi.set_variant(mi.variant().replace("_rgb", "_spectral"))
    try:
        return _render_final(o, log)
    finally:
        mi_msdi.set_variant(before)


def _render_final(o: FinalOptions, log=print) -> str:
    motion_path = os.path.join(o.run, "motion.npz")
    if not os.path.isfile(motion_path):
        raise FileNotFoundError(f"{o.run}: no motion.npz; give a folder written by `mi-msdi generate`")
    motion = load_motion(motion_path)
    own = run_assets(o.run)
    body = load_body(o.smplx or own.get("smplx") or "mannequin")
    human = GaussianHuman.create(o.human_ply or own.get("human_ply") or "procedural", body, count=o.count)
    frames = _frames(o.frames, len(motion))
    step = parse_frames(o.frames).step or 1  # the video plays at the motion's speed
    if not frames:
        raise UserError(f"--frames {o.frames!r} selects no frame of the {len(motion)}")
    n_time = o.blur_samples if o.shutter > 0 else 1
    offsets = (
        o.shutter * ((torch.arange(n_time, dtype=torch.float32) + 0.5) / n_time - 0.5) if n_time > 1 else torch.zeros(1)
    )
    out = o.out or os.path.join(o.run, "final")
    with torch.no_grad():
        means, quats, scales = human.pose(motion.X[frames])
        # the cameras frame the whole motion, whichever frames are rendered (so that renders of
        # parts of a motion match), and the human at the first rendered frame
        whole = human.pose(motion.X[::2])[0]
    pelvis = (motion.X[:, :3] + body.rest_joints()[0]).numpy()
    pts = [whole.reshape(-1, 3)[::40].numpy()]
    plan_path = os.path.join(o.run, "plan.json")
    if os.path.isfile(plan_path):
        try:
            for ob in read_json(plan_path, "plan")["scene"]["objects"]:
                pts.append(np.array([ob["aabb_min"], ob["aabb_max"]], dtype=np.float64).reshape(2, 3))
        except (KeyError, TypeError, ValueError) as e:
            if str(e).startswith(plan_path):
                raise
            raise UserError(
                f"{plan_path}: the plan has no valid scene.objects list ({type(e).__name__}: {e}); "
                "regenerate it with `mi-msdi generate`"
            ) from None
    scene_pts = np.concatenate(pts)
    cams = cameras_for(o.camera, pelvis, scene_pts, means[0].numpy(), frames, *film_size(o.res, o.aspect))
    atomic_write_bytes(
        os.path.join(out, "cameras.json"), json.dumps(_camera_record(cams, frames, means), indent=1).encode()
    )
    lo, hi = scene_pts.min(0), scene_pts.max(0)
    shapes = studio(
        os.path.join(o.run, "assets"), center=0.5 * (lo + hi), radius=0.5 * float(np.linalg.norm(hi - lo)), env=o.env
    )
    denoise = o.denoise and not o.spectral
    if denoise:
        _require_denoiser()
    integrator = mi.load_dict({"type": "gaussian_lit", "aovs": True, "aux": denoise, "matte": True})
    videos: dict[int, list] = {}
    spp_each = max(1, o.spp // n_time)
    with progress(len(frames) * len(cams[0]), "final render", "img", enabled=o.progress) as bar:
        for k, f in enumerate(frames):
            if n_time > 1:  # the human at times spread over the open shutter
                with torch.no_grad():
                    sub = human.pose(interpolate(motion.X, f + offsets))
            else:
                sub = (means[k : k + 1], quats[k : k + 1], scales[k : k + 1])
            clouds = [
                GaussianCloud(sub[0][j], sub[1][j], sub[2][j], human.cloud.opacities, human.cloud.sh)
                for j in range(n_time)
            ]
            desc = {"type": "scene", "human": ellipsoids_dict(clouds[0], spectral=o.spectral), **shapes}
            for v, cam in enumerate(cams[k]):
                desc[f"cam{v}"] = cam.to_dict(o.spp)
            scene = mi.load_dict(desc)
            params = mi.traverse(scene) if n_time > 1 else None
            acc: list = [0.0] * len(cams[k])
            for j, cloud in enumerate(clouds):
                if j:  # move the Gaussians (update() rebuilds the BVH)
                    for key, value in cloud_arrays(cloud).items():
                        if key in ("data", "gaussians"):
                            params[f"human.{key}"] = type(params[f"human.{key}"])(value.numpy().ravel())
                    params.update()
                for v in range(len(cams[k])):
                    acc[v] = acc[v] + np.array(integrator.render(scene, sensor=v, seed=f * n_time + j, spp=spp_each))
            for v in range(len(cams[k])):
                img = acc[v] / n_time
                if not np.all(np.isfinite(img)):
                    raise RuntimeError(f"frame {f}: the render holds NaN/inf")
                if denoise:  # the noisy render stays beside the denoised one
                    img, noisy = denoised(img), np.concatenate([img[..., :5], img[..., -1:]], -1)
                    write_exr(os.path.join(out, f"view{v}", f"{f:04d}_noisy.exr"), noisy, CHANNELS)
                write_exr(os.path.join(out, f"view{v}", f"{f:04d}.exr"), img, CHANNELS)
                write_png(os.path.join(out, f"view{v}", f"{f:04d}.png"), img[..., :3], o.exposure, o.view)
                videos.setdefault(v, []).append(img[..., :3])
                bar.update()
    for v, imgs in videos.items():
        if len(imgs) > 1:
            write_video(
                os.path.join(out, f"{o.camera}_view{v}.mp4"),
                imgs,
                fps=motion.fps / step,
                exposure=o.exposure,
                view=o.view,
            )
    log(f"final render ({mi.variant()}): {len(frames)} frames x {len(cams[0])} views at {o.spp} spp -> {out}/")
    return out
