"""Image output: linear Rec.709 EXR (OpenEXR) and sRGB PNG/MP4 (encoding via colour-science).

All writers are synchronous and atomic (temporary file + rename), never Mitsuba's asynchronous
``write_bitmap`` (after one asynchronous EXR write later synchronous writes hang in 3.9.1).
"""

from __future__ import annotations

import warnings

import numpy as np

from ..io import atomic_write as _atomic
from ..errors import UserError

with warnings.catch_warnings():  # colour-science warns that matplotlib (plotting only) is absent
    warnings.simplefilter("ignore")
    import colour


def _as_numpy(img) -> np.ndarray:
    if hasattr(img, "detach"):
        img = img.detach().cpu().numpy()
    return np.asarray(img, dtype=np.float32)


def linear_to_srgb(rgb: np.ndarray, exposure: float = 0.0) -> np.ndarray:
    """Linear Rec.709 -> display sRGB in [0,1] (IEC 61966-2-1 curve via colour-science)."""
    x = np.clip(_as_numpy(rgb) * (2.0**exposure), 0.0, None)
    return np.clip(colour.cctf_encoding(x, function="sRGB"), 0.0, 1.0)


VIEWS = ("srgb", "filmic")


def aces_filmic(x: np.ndarray) -> np.ndarray:
    """ACES filmic tone curve (Narkowicz 2015 fit of the RRT+ODT), linear -> display-linear [0,1]."""
    x = np.clip(np.asarray(x, np.float64), 0.0, None)
    return np.clip((x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14), 0.0, 1.0)


def view_transform(rgb: np.ndarray, view: str = "srgb", exposure: float = 0.0) -> np.ndarray:
    """Linear Rec.709 radiance -> display sRGB in [0,1]: a plain sRGB encode, or the filmic tone
    curve first (highlights roll off instead of clipping). ``exposure`` in stops."""
    if view not in VIEWS:
        raise UserError(f"unknown view transform {view!r}; choose one of {VIEWS}")
    x = np.clip(_as_numpy(rgb) * (2.0**exposure), 0.0, None)
    if view == "filmic":
        x = aces_filmic(x)
    return np.clip(colour.cctf_encoding(x, function="sRGB"), 0.0, 1.0)


def srgb_to_linear(rgb: np.ndarray) -> np.ndarray:
    return colour.cctf_decoding(np.clip(_as_numpy(rgb), 0.0, 1.0), function="sRGB")


def to_uint8(rgb_linear: np.ndarray, exposure: float = 0.0, view: str = "srgb") -> np.ndarray:
    return np.round(view_transform(rgb_linear, view, exposure) * 255.0).astype(np.uint8)


def write_uint8_png(path: str, img: np.ndarray) -> None:
    """Write an (H,W,3|4) uint8 image (already display-encoded) as a PNG, atomically."""
    import imageio.v3 as iio

    _atomic(path, lambda p: iio.imwrite(p, np.asarray(img, np.uint8), extension=".png"))


def write_png(path: str, img, exposure: float = 0.0, view: str = "srgb") -> None:
    """Write (H,W,3|4+) linear radiance as an 8-bit sRGB PNG (RGB, or RGBA when a 4th channel
    holds alpha) through the view transform ``view`` ('srgb' or 'filmic')."""
    import imageio.v3 as iio

    a = _as_numpy(img)
    rgb = to_uint8(a[..., :3], exposure, view)
    if a.shape[-1] >= 4:
        alpha = np.round(np.clip(a[..., 3:4], 0, 1) * 255).astype(np.uint8)
        rgb = np.concatenate([rgb, alpha], -1)
    _atomic(path, lambda p: iio.imwrite(p, rgb, extension=".png"))


def write_exr(path: str, img, channels: tuple[str, ...] = ("R", "G", "B", "A", "depth"), half: bool = False) -> None:
    """Write (H,W,C) linear data as an EXR with named channels (the first C of ``channels``)."""
    import OpenEXR

    a = _as_numpy(img)
    if a.ndim == 2:
        a = a[..., None]
    if a.shape[-1] > len(channels):
        raise ValueError(f"{path}: image has {a.shape[-1]} channels but only {len(channels)} names")
    dt = np.float16 if half else np.float32
    chans = {name: np.ascontiguousarray(a[..., i].astype(dt)) for i, name in enumerate(channels[: a.shape[-1]])}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}

    def write(p):
        with OpenEXR.File(header, chans) as f:
            f.write(p)

    _atomic(path, write)


def read_exr(path: str) -> dict[str, np.ndarray]:
    """Read every channel of an EXR as a dict name -> (H,W) array."""
    import OpenEXR

    with OpenEXR.File(path, separate_channels=True) as f:
        return {name: np.array(ch.pixels) for name, ch in f.channels().items()}


def write_video(path: str, frames: list, fps: float = 20.0, exposure: float = 0.0, view: str = "srgb") -> None:
    """Write linear frames (H,W,3+) as an H.264 MP4 (imageio-ffmpeg's bundled ffmpeg) at ``fps``
    (callers pass the motion's rate over the frame step, so a video lasts as long as the motion),
    with the index in front (``+faststart``) so that browsers stream it."""
    import imageio.v2 as iio2

    def write(p):
        with iio2.get_writer(
            p,
            format="FFMPEG",
            fps=fps,
            codec="libx264",
            quality=8,
            macro_block_size=1,
            ffmpeg_log_level="error",
            ffmpeg_params=["-movflags", "+faststart"],
        ) as w:
            for fr in frames:
                w.append_data(to_uint8(_as_numpy(fr)[..., :3], exposure, view))

    _atomic(path, write)


def contact_sheet(images: list, columns: int, labels: list[str] | None = None) -> np.ndarray:
    """Tile equally sized (H,W,C) linear images row-major into one image; ``labels`` (one per
    image, e.g. "view 0 | frame 30 | 1.50 s") are written in the top-left corner of each tile,
    white on a dark band (drawn in linear values, so any view transform keeps them legible)."""
    imgs = [_as_numpy(i) for i in images]
    h, w, c = imgs[0].shape
    rows = (len(imgs) + columns - 1) // columns
    sheet = np.zeros((rows * h, columns * w, c), np.float32)
    for k, im in enumerate(imgs):
        r, q = divmod(k, columns)
        tile = im.astype(np.float32).copy()
        if labels is not None:
            tile = _label(tile, labels[k])
        sheet[r * h : (r + 1) * h, q * w : (q + 1) * w] = tile
    return sheet


def _label(tile: np.ndarray, text: str) -> np.ndarray:
    from PIL import Image, ImageDraw, ImageFont

    h, w = tile.shape[:2]
    font = ImageFont.load_default()
    mask = Image.new("L", (w, h), 0)
    draw = ImageDraw.Draw(mask)
    x0, y0, x1, y1 = draw.textbbox((3, 2), text, font=font)
    band = np.zeros((h, w), np.float32)
    band[: min(h, y1 + 2), : min(w, x1 + 3)] = 0.65
    draw.text((3, 2), text, fill=255, font=font)
    ink = np.asarray(mask, np.float32)[..., None] / 255.0
    out = tile * (1.0 - band[..., None])
    out[..., :3] = out[..., :3] * (1.0 - ink) + ink
    return out
