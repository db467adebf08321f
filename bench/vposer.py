"""Calibration of the plausibility judge: per-frame KL (nats) of the shipped VPoser-layout judge
on held-out corpus poses, the same poses with Gaussian noise on every joint's axis-angle, uniformly
random rotations, and the motions of run folders given on the command line.

    python bench/vposer.py [--corpus data/corpus.npz] [--judge PATH] [RUN_DIR ...]
"""

from __future__ import annotations

import argparse
import glob
import os
import sys

import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from mi_msdi.body.motion import load_motion  # noqa: E402
from mi_msdi.metrics.vposer import corpus_poses, load_vposer, pose_kl, random_poses  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="*")
    ap.add_argument("--corpus", default=os.path.join(ROOT, "data", "corpus.npz"))
    ap.add_argument("--judge", default=None)
    args = ap.parse_args(argv)
    judge = load_vposer(args.judge)
    g = torch.Generator().manual_seed(0)
    rows = []
    with torch.no_grad():
        if os.path.isfile(args.corpus):
            held = corpus_poses(args.corpus, holdout=True)
            for s in (0.0, 0.1, 0.2, 0.4, 0.8):
                kl = judge.kl(held + s * torch.randn(held.shape, generator=g))
                rows.append(("held-out corpus poses" + (f" + N(0, {s}²) rad" if s else ""), len(held), kl))
        rows.append(("uniformly random rotations", 10000, judge.kl(random_poses(10000, g))))
        for run in args.runs:
            for f in sorted(glob.glob(os.path.join(run, "*.npz"))):
                X = load_motion(f).X
                rows.append((os.path.relpath(f, ROOT), len(X), pose_kl(torch.as_tensor(X), judge)))
    print("| poses | frames | median KL | mean KL | 95th pct |\n|---|---:|---:|---:|---:|")
    for name, n, kl in rows:
        print(f"| {name} | {n} | {kl.median():.1f} | {kl.mean():.1f} | {kl.quantile(0.95):.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
