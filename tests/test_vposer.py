"""The plausibility judge: VPoser v2's layout and key names, official weights, the shipped judge."""

from __future__ import annotations

import os
from importlib.resources import files

import numpy as np
import pytest
import torch

from mi_msdi.metrics.vposer import VPoser, VPoserError, body_pose_aa, load_vposer, pose_kl, random_poses

# VPoser v2's state-dict keys (human_body_prior/models/vposer_model.py: the Sequential indices of
# encoder_net and decoder_net), as its Lightning trainer saves them (prefix "vp_model.")
OFFICIAL_KEYS = (
    [
        f"encoder_net.{i}.{p}"
        for i in (1, 4)
        for p in ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")
    ]
    + [f"encoder_net.{i}.{p}" for i in (2, 6, 7) for p in ("weight", "bias")]
    + [f"encoder_net.8.{h}.{p}" for h in ("mu", "logvar") for p in ("weight", "bias")]
    + [f"decoder_net.{i}.{p}" for i in (0, 3, 5) for p in ("weight", "bias")]
)


def corpus_X():
    d = np.load(str(files("mi_msdi") / "data" / "prior_eval_windows.npz"))
    return torch.tensor(d["X"].reshape(-1, 135), dtype=torch.float32)


def test_layout_has_the_official_keys_and_shapes():
    sd = VPoser().state_dict()
    assert sorted(sd) == sorted(OFFICIAL_KEYS)
    assert sd["encoder_net.2.weight"].shape == (512, 63) and sd["encoder_net.8.mu.weight"].shape == (32, 512)
    assert sd["decoder_net.5.weight"].shape == (126, 512)


def test_official_lightning_checkpoint_loads(tmp_path):
    torch.manual_seed(1)
    ref = VPoser().eval()
    for m in ref.modules():  # non-trivial batch-norm statistics, as a trained model has
        if isinstance(m, torch.nn.BatchNorm1d):
            m.running_mean.normal_()
            m.running_var.uniform_(0.5, 2.0)
    folder = tmp_path / "V02_05" / "snapshots"
    folder.mkdir(parents=True)
    ck = {"epoch": 13, "state_dict": {f"vp_model.{k}": v for k, v in ref.state_dict().items()}, "optimizer_states": []}
    path = folder / "V02_05_epoch=13_val_loss=0.03.ckpt"
    torch.save(ck, path)
    aa = body_pose_aa(corpus_X()[:50])
    for where in (str(path), str(tmp_path / "V02_05")):
        judge = load_vposer(where)
        assert torch.equal(judge.kl(aa), ref.kl(aa))
        assert judge.info["source"] == "official VPoser v2"


def test_kl_is_the_closed_form_of_the_posterior():
    judge = load_vposer()
    aa = body_pose_aa(corpus_X()[:20])
    q = judge.posterior(aa)
    p = torch.distributions.Normal(torch.zeros_like(q.loc), torch.ones_like(q.scale))
    want = torch.distributions.kl_divergence(q, p).sum(-1)
    assert torch.allclose(judge.kl(aa), want, rtol=1e-5, atol=1e-5)


def test_shipped_judge_prefers_real_poses():
    judge = load_vposer()
    X = corpus_X()
    real = pose_kl(X, judge)
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        rand = judge.kl(random_poses(len(X), g))
        aa = body_pose_aa(X)
        noisy = [float(judge.kl(aa + s * torch.randn(aa.shape, generator=g)).median()) for s in (0.2, 0.4, 0.8)]
    assert real.median() < rand.median() / 4
    assert float(real.median()) < noisy[0] < noisy[1] < noisy[2]  # grows with the corruption


def test_errors_name_the_file(tmp_path):
    with pytest.raises(VPoserError, match="VPoser weights not found"):
        load_vposer(str(tmp_path / "missing.ckpt"))
    torch.save({"state_dict": {"foo": torch.zeros(1)}}, tmp_path / "bad.ckpt")
    with pytest.raises(VPoserError, match="not VPoser v2 weights"):
        load_vposer(str(tmp_path / "bad.ckpt"))
    os.makedirs(tmp_path / "empty")
    with pytest.raises(VPoserError, match="no snapshots"):
        load_vposer(str(tmp_path / "empty"))
