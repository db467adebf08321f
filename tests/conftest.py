import os
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(ROOT), "shared")
FIXTURES = os.path.join(SHARED, "fixtures")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import mi_msdi  # noqa: E402

mi_msdi.init()  # Dr.Jit, Mitsuba and the plugins


@pytest.fixture(scope="session")
def fixture_dir():
    if not os.path.isdir(FIXTURES):
        pytest.skip(f"shared fixtures not found at {FIXTURES} (they live in ../shared/fixtures)")
    return FIXTURES


@pytest.fixture(scope="session")
def train_ply(fixture_dir):
    path = os.path.join(fixture_dir, "gaussians", "train-1000.ply")
    if not os.path.isfile(path):
        pytest.skip(f"{path} missing")
    return path


@pytest.fixture(scope="session")
def mannequin():
    from mi_msdi.body.models import MannequinBody

    return MannequinBody()


@pytest.fixture(scope="session")
def smplx_file(tmp_path_factory):
    from synthetic_smplx import make_smplx_npz

    d = tmp_path_factory.mktemp("smplx")
    return make_smplx_npz(d / "SMPLX_NEUTRAL.npz")


@pytest.fixture(params=["llvm_ad_rgb"])
def variant(request):
    """Variant fixture in Mitsuba's style (CPU here; cuda_ad_rgb is added when available)."""
    import mitsuba as mi

    mi_msdi.set_variant(request.param)
    return mi.variant()


TINY_RUN = dict(res=32, spp=1, count=1500, render_every=30, progress=False, sample_steps=10)  # a cheap generate


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """One small ``generate`` run shared by the tests that read a run folder (never write into it):
    (folder, metrics)."""
    from mi_msdi.optimise.msdi import MSDIConfig
    from mi_msdi.pipeline.generate import GenerateOptions, generate

    out = str(tmp_path_factory.mktemp("tiny_run") / "run")
    metrics = generate(
        GenerateOptions(
            "walk four meters toward a table two meters away",
            out=out,
            msdi=MSDIConfig(iterations=6, checkpoint_every=3),
            **TINY_RUN,
        ),
        log=lambda m: None,
    )
    return out, metrics


@pytest.fixture(scope="module")
def tiny_prior(tmp_path_factory, mannequin):
    """A tiny prior trained for a few steps on a synthetic feature corpus (mechanics only)."""
    import numpy as np
    import torch

    from mi_msdi.body.features import DIM as FDIM, motion_to_features
    from mi_msdi.body.motion import X_from_axis_angle
    from mi_msdi.prior.model import MDMConfig
    from mi_msdi.prior.prior import TrainConfig, train_prior
    from mi_msdi.prior.text import TableEncoder

    d = tmp_path_factory.mktemp("prior")
    rng = np.random.default_rng(0)
    n, T = 24, 20
    X = torch.stack(
        [
            X_from_axis_angle(
                np.cumsum(rng.normal(scale=0.02, size=(T, 3)), 0) + [0, 0.9, 0],
                rng.normal(scale=0.1, size=(T, 3)),
                rng.normal(scale=0.2, size=(T, 63)),
            )
            for _ in range(n)
        ]
    )
    with torch.no_grad():
        Fe = motion_to_features(X, mannequin)
    texts = np.array(["a person walks forward|someone walks"] * (n // 2) + ["a person stands still"] * (n // 2))
    np.savez(
        d / "corpus.npz",
        F=Fe.numpy().astype(np.float32),
        X=X.numpy().astype(np.float32),
        lengths=np.array([T - 4 * (i % 2) for i in range(n)], np.int32),
        texts=texts,
        names=np.array([str(i) for i in range(n)]),
        holdout=np.arange(n) % 6 == 0,
        fps=np.float32(20),
        max_len=np.int32(T),
        layout=np.str_("hml263"),
    )
    vocab = ["a person walks forward", "someone walks", "a person stands still"]
    enc = TableEncoder({t: torch.randn(8, generator=torch.Generator().manual_seed(i)) for i, t in enumerate(vocab)})
    prior = train_prior(
        str(d / "corpus.npz"),
        str(d / "tiny.pt"),
        MDMConfig(nfeats=FDIM, latent_dim=32, ff_size=64, num_layers=1, num_heads=2, text_dim=8),
        TrainConfig(steps=4, batch=4, log_every=2, min_len=8),
        text_encoder=enc,
        progress=False,
        log=lambda *a: None,
    )
    return prior, str(d / "tiny.pt"), str(d / "corpus.npz"), enc
