"""How the per-activity Fréchet distance of ``mi-msdi eval-prior`` depends on how many motions
estimate it: the real-vs-real distance (training windows against the held-out ones) for 6 to 128
training windows, 5 draws each, and the shipped prior's samples for 6, 12 and 24 motions; the
per-frame features and channel scaling of ``eval_prior.activity_table``.

    .venv/bin/python bench/fd_count.py [--activity walk] [--samples 24] [--corpus data/corpus.npz]
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--activity", default="walk")
    ap.add_argument("--samples", type=int, default=24)
    ap.add_argument("--corpus", default="data/corpus.npz")
    ap.add_argument("--prior", default=None, help="checkpoint (default: the shipped one)")
    a = ap.parse_args()

    import numpy as np
    import torch

    from mi_msdi.body.models import MannequinBody
    from mi_msdi.metrics import motion as M
    from mi_msdi.pipeline.eval_prior import _frames
    from mi_msdi.prior.prior import MotionPrior

    prior, body = MotionPrior.load(a.prior), MannequinBody()
    d = np.load(a.corpus)
    rng = np.random.default_rng(0)
    ref = np.sort(rng.choice(np.flatnonzero(~d["holdout"]), 256, replace=False))
    scale = _frames(prior, torch.from_numpy(d["X"][ref]), d["lengths"][ref], body).std(0)
    live = scale > 1e-4
    scale = np.where(live, scale, 1.0)

    def frames_of(idx):
        return (_frames(prior, torch.from_numpy(d["X"][idx]), d["lengths"][idx], body) / scale)[:, live]

    held = np.flatnonzero((d["activity"] == a.activity) & d["holdout"])
    train = np.flatnonzero((d["activity"] == a.activity) & ~d["holdout"])
    real_h = frames_of(held[:32])
    print(f"{a.activity}: {len(train)} training, {len(held)} held-out windows (32 of them the reference)")
    print("| motions | real-vs-real FD (mean ± std of 5 draws) | samples' FD (mean ± std of 5 draws) |")
    print("|---:|---:|---:|")
    pick = held[rng.integers(0, len(held), a.samples)]
    L = int(np.median(d["lengths"][held]))
    G = [
        (
            _frames(prior, prior.sample(d["texts"][i].split("|")[0], frames=L, steps=30, seed=k, body=body), [L], body)
            / scale
        )[:, live]
        for k, i in enumerate(pick)
    ]
    for n in (6, 8, 12, 16, 24, 32, 64, 128):
        real = [
            M.frechet_distance(frames_of(np.sort(rng.choice(train, min(n, len(train)), replace=False))), real_h)
            for _ in range(5)
        ]
        gen = (
            [
                M.frechet_distance(np.concatenate([G[i] for i in rng.choice(len(G), n, replace=False)]), real_h)
                for _ in range(5)
            ]
            if n <= len(G)
            else []
        )
        cell = f"{np.mean(gen):.1f} ± {np.std(gen):.1f}" if gen else ""
        print(f"| {n} | {np.mean(real):.1f} ± {np.std(real):.1f} | {cell} |", flush=True)


if __name__ == "__main__":
    main()
