"""Training-recipe variants of the prior at one step budget, side by side in one process.

    .venv/bin/python bench/prior_recipe.py [--steps 1200] [--variants x0,skip,skip+known]

Each variant trains ``--steps`` steps with the same seed, data and model size (``mi-msdi
train-prior`` defaults otherwise), then is measured as ``bench/gait.py`` does, on fewer samples:
20 unconstrained "a person walks forward" samples (planted fraction, steps/s, speed, frozen legs)
and the root imposed on a straight line at 0.9 and 1.5 m/s (4 samples each; steps/s and the
OmniControl skating ratio). Variants: ``x0`` (MDM's x0 prediction), ``skip`` (x̂0 = √ᾱ x_t +
√(1-ᾱ) F, v-prediction), ``+known`` (root velocities given clean to the network in half the
samples, CondMDI-style), ``+v`` (the x̂0 loss weighted as v-prediction's, ``loss_gamma = inf``)
or ``+g5`` (``loss_gamma = 5``, Min-SNR-like; without either, MDM's uniform x0 loss), ``+ag``
(autoguidance against the EMA at half the run, ``guide_at = 0.5``); ``shipped`` measures the
shipped checkpoint (its recipe: ``x0+known+g5+ag``). Also the denoising error
(normalised MSE of x̂0 on 16 corpus windows) per timestep. Checkpoints go to ``--out`` (default
data/recipe_<variant>.pt); ``--measure-only`` measures existing ones.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "bench"))

from gait import summarise, table  # noqa: E402

from mi_msdi.body import features as hml  # noqa: E402
from mi_msdi.body.models import MannequinBody  # noqa: E402
from mi_msdi.metrics.evaluate import gait_figures  # noqa: E402
from mi_msdi.prior.prior import MotionPrior, RootControl, TrainConfig, train_prior  # noqa: E402


def measure(prior: MotionPrior, body, frames: int = 120) -> dict:
    def figs(f):
        return [gait_figures(hml.features_to_motion(fi, body, fit_iters=30), body) for fi in f]

    free = summarise(figs(prior.sample_features("a person walks forward", frames, n=20, seed=0)))
    row = {
        "planted": free["planted"],
        "steps/s": free["steps/s"],
        "speed m/s": free["speed m/s"],
        "frozen": free["frozen"],
    }
    for v in (0.9, 1.5):
        s = summarise(
            figs(
                prior.sample_features(
                    "a person walks forward", frames, n=4, seed=1, control=RootControl.line(frames, v)
                )
            )
        )
        row[f"steps/s @{v}"] = s["steps/s"]
        row[f"skating @{v}"] = s["skating (OmniControl)"]
    return row


def denoising_error(prior: MotionPrior, corpus: str, ts=(10, 50, 200, 500, 800), windows: int = 16) -> dict:
    """Normalised MSE of x̂0 against x0 on corpus windows of 80 frames, per timestep (no CFG)."""
    import numpy as np

    d = np.load(corpus)
    F, lengths, texts = d["F"], d["lengths"], d["texts"]  # each npz access decompresses: load once
    idx = [i for i in range(len(texts)) if lengths[i] >= 80][::60][:windows]
    x = prior.normalise(torch.from_numpy(np.stack([F[i][:80] for i in idx])))
    emb = prior.embed([texts[i].split("|")[0] for i in idx])
    gen = torch.Generator().manual_seed(0)
    out = {}
    for t in ts:
        tt = torch.full((len(idx),), t)
        with torch.no_grad():
            x0 = prior.denoise(prior.schedule.q_sample(x, tt, torch.randn(x.shape, generator=gen)), tt, emb, 1.0)
        out[f"mse t={t}"] = float(((x0 - x) ** 2).mean())
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1200)
    ap.add_argument("--variants", default="x0,skip,skip+known")
    ap.add_argument("--corpus", default=os.path.join(ROOT, "data", "corpus.npz"))
    ap.add_argument("--out", default=os.path.join(ROOT, "data", "recipe_{}.pt"))
    ap.add_argument("--measure-only", action="store_true", help="measure existing checkpoints")
    args = ap.parse_args(argv)
    torch.set_num_threads(2)
    body = MannequinBody()
    rows = []
    for v in args.variants.split(","):
        pred, *flags = v.split("+")
        gamma = [float("inf") if f == "v" else float(f[1:]) for f in flags if f == "v" or f.startswith("g")]
        out = args.out.format(v.replace("+", "_"))
        t0 = time.time()
        if not args.measure_only and v != "shipped":
            cfg = TrainConfig(
                steps=args.steps,
                prediction=pred,
                p_known=0.5 if "known" in flags else 0.0,
                loss_gamma=gamma[0] if gamma else 1.0,
                guide_at=0.5 if "ag" in flags else 0.0,
                log_every=100,
            )
            train_prior(args.corpus, out, cfg=cfg, progress=False, log=lambda m: print(m, flush=True))
        prior = MotionPrior.load(None if v == "shipped" else out)
        rows.append(
            {
                "variant": v,
                "train s": round(time.time() - t0),
                **measure(prior, body),
                **denoising_error(prior, args.corpus),
            }
        )
        print(table(rows[-1:], list(rows[-1])), flush=True)
    print(f"\n## Recipe variants, {args.steps} steps each\n")
    print(table(rows, list(rows[0])))
    return 0


if __name__ == "__main__":
    sys.exit(main())
