"""Do the prior's legs follow a root it is given? Side by side in one process, for one or more priors.

    .venv/bin/python bench/root_known.py [--prior A.pt --prior B.pt] [--windows 16]

On ``--windows`` corpus walking windows of 120 frames (the time-warp 1.0 copies, seed 0):
1. One denoising step: the window noised to timestep t, the network's x̂0 with the root's
   velocities given clean (``known``) and without (``free``); the planted-foot fraction and the
   OmniControl skating ratio of the decoded x̂0 against the window's own.
2. Sampling from noise with the window's own root velocities imposed (the clean channels given to
   the network at every step, as ``RootControl`` does): the same two figures.
If 1. is close to the data at low t but 2. is not, the network has learned to finish a motion whose
legs are already placed but not to place them given the root; sampling knobs do not change 2.
Prints markdown tables; paste them into bench/RESULTS.md with the command.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import mi_msdi  # noqa: E402

mi_msdi.init()  # Dr.Jit, Mitsuba and the plugins
from mi_msdi.body import features as hml  # noqa: E402
from mi_msdi.body.models import MannequinBody  # noqa: E402
from mi_msdi.metrics.evaluate import gait_figures  # noqa: E402
from mi_msdi.prior.denoiser import impose_known  # noqa: E402
from mi_msdi.prior.load import load_prior  # noqa: E402
from mi_msdi.prior.prior import RootControl  # noqa: E402

FRAMES = 120


def figures(prior, feats, body) -> tuple[float, float]:
    """Median planted fraction and OmniControl skating of denormalised features (B,T,263)."""
    figs = [gait_figures(prior.decode(f, body, fit_iters=60), body) for f in feats]
    return (
        float(np.nanmedian([g["planted"] for g in figs])),
        float(np.nanmedian([g["skating_omnicontrol"] for g in figs])),
    )


def walking_windows(corpus: str, n: int):
    d = np.load(corpus)
    F, L, T, N = d["F"], d["lengths"], d["texts"], d["names"]
    idx = [i for i in range(len(T)) if "walks" in T[i] and L[i] >= FRAMES and "@1.0#" in N[i]]
    idx = sorted(np.random.default_rng(0).choice(idx, min(n, len(idx)), replace=False).tolist())
    return torch.stack([torch.from_numpy(F[i][:FRAMES]) for i in idx]), [str(T[i]).split("|")[0] for i in idx]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--prior", action="append", default=None, help="checkpoint (repeatable; default: the shipped one)")
    ap.add_argument("--windows", type=int, default=16)
    ap.add_argument("--corpus", default=os.path.join(ROOT, "data", "corpus.npz"))
    args = ap.parse_args(argv)
    torch.set_num_threads(2)
    body = MannequinBody()
    f0, texts = walking_windows(args.corpus, args.windows)
    B = len(f0)
    t0 = time.time()
    rows, samples = [], []
    for path in args.prior or [None]:
        prior = load_prior(path)
        name = os.path.basename(path) if path else "shipped"
        if not prior.net.root_known:
            print(f"{name}: not root-conditioned, skipped")
            continue
        x0 = prior.normalise(f0)
        emb = prior.embed(texts)
        gen = torch.Generator().manual_seed(0)
        known = torch.zeros(B, FRAMES, 4)
        known[..., :3] = 1  # the velocities, not the height: what a plan's RootControl gives
        data = figures(prior, f0, body)
        for t in (20, 100, 300, 600, 900):
            tt = torch.full((B,), t)
            xt = prior.schedule.q_sample(x0, tt, torch.randn(x0.shape, generator=gen))
            with torch.no_grad():
                a = prior.net(impose_known(xt, x0[..., hml.ROOT], known), tt, emb, known=known)
                b = prior.net(xt, tt, emb)
            a[..., hml.ROOT] = x0[..., hml.ROOT]
            pk, sk = figures(prior, prior.denormalise(a), body)
            pf, sf = figures(prior, prior.denormalise(b), body)
            rows.append(f"| {name} | {t} | {pk:.2f} | {pf:.2f} | {data[0]:.2f} | {sk:.3f} | {sf:.3f} | {data[1]:.3f} |")
        out = []
        for i in range(B):
            ctrl = RootControl(f0[i, :, hml.ROOT].clone(), known[i].clone())
            out.append(prior.sample_features(texts[i], FRAMES, n=1, control=ctrl, seed=1)[0])
        p, s = figures(prior, torch.stack(out), body)
        samples.append(f"| {name} | {p:.2f} | {data[0]:.2f} | {s:.3f} | {data[1]:.3f} |")
    print(f"## One denoising step on {B} corpus walking windows ({FRAMES} frames)\n")
    print("| prior | t | planted known | planted free | planted data | skating known | skating free | skating data |")
    print("|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    print("\n## Sampled from noise with the window's own root velocities imposed\n")
    print("| prior | planted | planted data | skating (OmniControl) | skating data |")
    print("|---|---|---|---|---|")
    print("\n".join(samples))
    print(f"\n({time.time() - t0:.0f} s, {torch.get_num_threads()} threads)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
