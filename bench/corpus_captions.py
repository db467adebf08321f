"""What a caption of the training corpus stands for: segments, frames, root speed, standing share.

    .venv/bin/python bench/corpus_captions.py [CORPUS.npz ...] [--caption TEXT ...]

For each corpus (default ``data/corpus.npz``) and caption (default: the walking, standing and
jumping captions the gait bench asks about): how many segments carry it (and have it first, the
label ``train-prior --balance`` counts), their frames, the mean root speed over those frames
(m/s, from the features' root linear velocity) and the share of frames whose root moves slower
than 0.3 m/s (the gait metrics' "moving" threshold), and of the moving frames the share that moves
backwards or sideways relative to the facing (the features' root velocity is in the heading
frame; averaged over 1 s; `mi_msdi.corpus.build.way_band`). A prior trained on crops of these segments
learns that mixture for the caption. Prints a markdown table; paste it into bench/RESULTS.md with
the command.
"""

from __future__ import annotations

import argparse
import collections
import os
import sys

import numpy as np
from scipy.ndimage import uniform_filter1d

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from mi_msdi.corpus.build import way_band  # noqa: E402

CAPTIONS = (
    "a person walks forward",
    "a person walks forward slowly",
    "a person walks forward and turns left",
    "a person walks forward slowly and turns left",
    "a person stands still",
    "a person jumps forward",
)


def caption_rows(path: str, captions) -> list[str]:
    z = np.load(path, allow_pickle=False)
    F, lengths, texts, held = z["F"], z["lengths"], z["texts"], z["holdout"]
    per = collections.defaultdict(list)  # caption -> per-frame root speeds of its segments
    off = collections.defaultdict(list)  # caption -> per moving frame: not moving forward
    first = collections.Counter()
    for i in np.flatnonzero(~held):
        labels = str(texts[i]).split("|")
        first[labels[0]] += 1
        v = np.linalg.norm(F[i, : lengths[i], 1:3], axis=1) * 20.0  # m per frame -> m/s
        side, along = uniform_filter1d(F[i, : lengths[i], 1:3] * 20.0, 20, axis=0, mode="nearest").T
        smooth = np.hypot(side, along)
        away = (
            way_band(along, -side, smooth)[smooth > 0.3] != 0
        )  # features' x is the body's left; way_band's side is + to the left
        for c in labels:
            per[c].append(v)
            off[c].append(away)
    rows = []
    for c in captions:
        v = np.concatenate(per[c]) if per[c] else np.zeros(0)
        rows.append(
            f"| {os.path.relpath(path)} | {c} | {len(per[c])} | {first[c]} | {len(v)} | "
            f"{v.mean() if len(v) else float('nan'):.2f} | {(v < 0.3).mean() if len(v) else float('nan'):.2f} | "
            f"{np.concatenate(off[c]).mean() if off[c] else float('nan'):.2f} |"
        )
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("corpus", nargs="*", default=[os.path.join(ROOT, "data", "corpus.npz")])
    ap.add_argument("--caption", action="append", default=None)
    args = ap.parse_args(argv)
    print(
        "| corpus | caption | training segments | first label | frames | root speed m/s | frames < 0.3 m/s | moving not forward |\n"
        "|---|---|---:|---:|---:|---:|---:|---:|"
    )
    for path in args.corpus:
        if not os.path.isfile(path):
            print(
                f"corpus_captions: {path}: not found; build it with `mi-msdi build-corpus --out {path}`",
                file=sys.stderr,
            )
            return 2
        print("\n".join(caption_rows(path, args.caption or CAPTIONS)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
