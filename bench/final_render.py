"""Final renders of a run: seconds per frame (4 default views) at given films, and what each view
shows at the first frame (the human's share of the frame height, mean luminance, the brightest
pixel: an emitter in sight would be > 3).

    python bench/final_render.py out/demo [--frames 4] [--spp 16] [--films 512x512 512x288]

Each film renders frame 0 once (Dr.Jit compiles its kernels there), then ``--frames`` frames;
the time per frame is that second run's, denoising included.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from mi_msdi.render.final import FinalOptions, render_final  # noqa: E402
from mi_msdi.render.images import read_exr  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--films", nargs="+", default=["512x512", "512x288"])
    ap.add_argument("--no-denoise", action="store_true")
    args = ap.parse_args(argv)
    print(
        "| film | spp | denoise | s / frame (4 views) | view | human fill at frame 0 | mean luminance | max luminance |"
    )
    print("|---|---:|---|---:|---:|---:|---:|---:|")
    for film in args.films:
        w, h = (int(v) for v in film.split("x"))
        with tempfile.TemporaryDirectory() as tmp:
            base = dict(spp=args.spp, res=w, aspect=w / h, denoise=not args.no_denoise, progress=False)
            render_final(
                FinalOptions(args.run, out=os.path.join(tmp, "warm"), frames="0:1", **base), log=lambda m: None
            )
            t0 = time.perf_counter()
            out = render_final(
                FinalOptions(args.run, out=os.path.join(tmp, "timed"), frames=f"0:{args.frames}", **base),
                log=lambda m: None,
            )
            per_frame = (time.perf_counter() - t0) / args.frames
            cams = json.load(open(os.path.join(out, "cameras.json")))["frames"][0]["views"]
            for v, cam in enumerate(cams):
                d = read_exr(os.path.join(out, f"view{v}", "0000.exr"))
                lum = np.stack([d[c] for c in "RGB"], -1) @ np.array([0.2126, 0.7152, 0.0722])
                lead = (
                    f"| {film} | {args.spp} | {'no' if args.no_denoise else 'yes'} | {per_frame:.1f} "
                    if v == 0
                    else "| | | | "
                )
                print(f"{lead}| {v} | {cam['human_fill']:.2f} | {lum.mean():.3f} | {lum.max():.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
