import math
import os
from dataclasses import replace

import numpy as np
import pytest
import torch

from mi_msdi.body.motion import DIM, Motion, X_from_axis_angle, joint_positions
from mi_msdi.prior.diffusion import cosine_alphas_cumprod
from mi_msdi.prior.guidance import MSDS, MSDSConfig, WEIGHTINGS
from mi_msdi.prior.model import MDM, MDMConfig, load_official_state_dict
from mi_msdi.prior.prior import MotionPrior, PriorError, SampleOptions, TrainConfig, default_checkpoint, train_prior
from mi_msdi.corpus.retarget import CHILD, PARENTS22
from mi_msdi.body.features import DIM as FDIM


def test_official_configuration_has_official_keys_and_shapes():
    m = MDM(MDMConfig.official())
    sd = m.state_dict()
    assert len(sd) == 108
    assert abs(sum(p.numel() for p in m.parameters()) / 1e6 - 17.88) < 0.01
    shapes = {
        "input_process.poseEmbedding.weight": (512, 263),
        "output_process.poseFinal.weight": (263, 512),
        "embed_text.weight": (512, 512),
        "embed_timestep.time_embed.0.weight": (512, 512),
        "embed_timestep.time_embed.2.weight": (512, 512),
        "seqTransEncoder.layers.7.linear1.weight": (1024, 512),
        "seqTransEncoder.layers.0.self_attn.in_proj_weight": (1536, 512),
    }
    for k, s in shapes.items():
        assert tuple(sd[k].shape) == s, k
    assert "sequence_pos_encoder.pe" in sd and "embed_timestep.sequence_pos_encoder.pe" in sd
    # an official-style EMA checkpoint loads (CLIP and pe keys dropped, strict=False)
    ck = {"model_avg": {**{k: v.clone() for k, v in sd.items()}, "clip_model.token_embedding.weight": torch.zeros(1)}}
    missing, unexpected = load_official_state_dict(MDM(MDMConfig.official()), ck)
    assert unexpected == [] and set(missing) <= {"sequence_pos_encoder.pe", "embed_timestep.sequence_pos_encoder.pe"}


def test_cosine_schedule_values():
    a = cosine_alphas_cumprod(1000)
    assert a[0].item() == pytest.approx(0.99996, abs=1e-5)
    assert a[500].item() == pytest.approx(0.492, abs=1e-3)
    assert a[999].item() == pytest.approx(2.4e-9, rel=0.05)


def test_checkpoint_round_trip_and_errors(tiny_prior, tmp_path):
    prior, path, _, enc = tiny_prior
    again = MotionPrior.load(path, text_encoder=enc)
    x = torch.randn(2, 20, FDIM)
    t = torch.tensor([10, 500])
    e = enc(["a person walks forward"] * 2)
    torch.testing.assert_close(again.denoise(x, t, e), prior.denoise(x, t, e), atol=2e-3, rtol=1e-2)  # fp16 storage
    with pytest.raises(PriorError, match="not found"):
        MotionPrior.load(str(tmp_path / "nope.pt"))
    (tmp_path / "bad.pt").write_bytes(b"junk")
    with pytest.raises(PriorError, match="not a readable"):
        MotionPrior.load(str(tmp_path / "bad.pt"))


def test_checkpoint_keeps_the_parameterisation_and_root_conditioning(tiny_prior, tmp_path):
    prior, path, _, enc = tiny_prior
    again = MotionPrior.load(path, text_encoder=enc)
    assert (again.model.prediction, again.model.root_known) == (TrainConfig.prediction, TrainConfig.p_known > 0)
    torch.testing.assert_close(again.model.known_embed.weight, prior.model.known_embed.weight, atol=1e-3, rtol=1e-2)
    ck = torch.load(path, weights_only=False)  # a checkpoint written before either existed: plain MDM
    del ck["prediction"], ck["known_embed"]
    torch.save(ck, tmp_path / "old.pt")
    old = MotionPrior.load(str(tmp_path / "old.pt"), text_encoder=enc)
    assert (old.model.prediction, old.model.root_known) == ("x0", False)
    ck["prediction"] = "eps"
    torch.save(ck, tmp_path / "bad.pt")
    with pytest.raises(PriorError, match="bad.pt: prediction 'eps'"):
        MotionPrior.load(str(tmp_path / "bad.pt"), text_encoder=enc)


def test_skip_parameterisation_is_the_identity_at_low_noise():
    from mi_msdi.prior.denoiser import Denoiser
    from mi_msdi.prior.diffusion import Schedule

    mdm = MDM(MDMConfig(nfeats=FDIM, latent_dim=16, ff_size=32, num_layers=1, num_heads=2, text_dim=8)).eval()
    torch.nn.init.zeros_(mdm.output_process.poseFinal.weight)
    torch.nn.init.zeros_(mdm.output_process.poseFinal.bias)  # F = 0
    sched = Schedule.cosine(1000)
    x = torch.randn(2, 6, FDIM)
    t = torch.tensor([0, 600])
    skip, x0 = Denoiser(mdm, sched, "skip"), Denoiser(mdm, sched, "x0")
    a = sched.abar(t)[:, None, None]
    torch.testing.assert_close(skip(x, t), a.sqrt() * x)  # x̂0 = √ᾱ x_t + √(1-ᾱ)·0
    assert (skip(x, t)[0] - x[0]).abs().max() < 1e-4 and x0(x, t).abs().max() == 0
    with pytest.raises(ValueError, match="prediction"):
        Denoiser(mdm, sched, "eps")


def test_v_weighting_makes_the_x0_loss_the_networks_own_loss():
    """With the skip parameterisation, min(SNR+1, ∞)·|x̂0 - x0|² = |F - F*|² (F* the output that
    reproduces x0 exactly, i.e. -v): every timestep weighs alike in the network's output."""
    from mi_msdi.prior.denoiser import Denoiser
    from mi_msdi.prior.diffusion import Schedule
    from mi_msdi.prior.prior import timestep_weight

    torch.manual_seed(1)
    sched = Schedule.cosine(1000)
    mdm = MDM(MDMConfig(nfeats=FDIM, latent_dim=16, ff_size=32, num_layers=1, num_heads=2, text_dim=8)).eval()
    net = Denoiser(mdm, sched, "skip")
    x0, noise = torch.randn(3, 5, FDIM), torch.randn(3, 5, FDIM)
    t = torch.tensor([0, 50, 900])
    x_t = sched.q_sample(x0, t, noise)
    a = sched.abar(t)[:, None, None]
    F_star = (x0 - a.sqrt() * x_t) / (1 - a).sqrt()
    lhs = timestep_weight(sched, t, math.inf)[:, None, None] * (net(x_t, t) - x0) ** 2
    torch.testing.assert_close(lhs, (mdm(x_t, t) - F_star) ** 2, rtol=2e-3, atol=1e-4)
    torch.testing.assert_close(timestep_weight(sched, t, 1.0), torch.ones(3))  # MDM's uniform loss
    w5 = timestep_weight(sched, t, 5.0)
    assert w5[0] == w5[1] == 5.0 and 1.0 < w5[2] < 1.1  # capped at low noise, ~1 at high noise
    with pytest.raises(ValueError, match="loss_gamma"):
        timestep_weight(sched, t, 0.5)


def test_known_root_channels_condition_the_network():
    from mi_msdi.body import features as hml
    from mi_msdi.prior.denoiser import Denoiser, KnownRoot
    from mi_msdi.prior.diffusion import Schedule

    torch.manual_seed(0)
    mdm = MDM(MDMConfig(nfeats=FDIM, latent_dim=16, ff_size=32, num_layers=1, num_heads=2, text_dim=8)).eval()
    net = Denoiser(mdm, Schedule.cosine(1000), "skip", root_known=True)
    x = torch.randn(2, 6, FDIM)
    t = torch.tensor([300, 300])
    known = torch.ones(2, 6, 4)
    torch.testing.assert_close(net(x, t, known=known), net(x, t))  # zero-initialised: starts as plain MDM
    torch.nn.init.normal_(net.known_embed.weight)
    assert not torch.allclose(net(x, t, known=known), net(x, t))  # the mask reaches the tokens
    value = torch.randn(2, 6, 4)
    y = x.clone()
    y[..., hml.ROOT] += 5.0  # what x_t holds in the known channels does not matter: the plan's value is used
    call = KnownRoot(net, value, known)
    torch.testing.assert_close(call(x, t), call(y, t))
    text = torch.randn(2, 8)  # classifier-free guidance doubles the batch
    assert call(
        torch.cat([x, x]), torch.cat([t, t]), torch.cat([text, text]), torch.tensor([False, False, True, True])
    ).shape == (4, 6, FDIM)


def test_training_is_deterministic(tiny_prior, tmp_path):
    _, _, corpus, enc = tiny_prior
    cfg = MDMConfig(nfeats=FDIM, latent_dim=32, ff_size=64, num_layers=1, num_heads=2, text_dim=8)
    tc = TrainConfig(steps=3, batch=4, min_len=8)
    a = train_prior(corpus, str(tmp_path / "a.pt"), cfg, tc, text_encoder=enc, progress=False, log=lambda *a: None)
    b = train_prior(corpus, str(tmp_path / "b.pt"), cfg, tc, text_encoder=enc, progress=False, log=lambda *a: None)
    for (k, v), w in zip(a.model.state_dict().items(), b.model.state_dict().values()):
        assert torch.equal(v, w), k


def test_fine_tuning_starts_from_the_checkpoint(tiny_prior, tmp_path):
    """TrainConfig.init: zero learning-rate steps from a checkpoint give back its weights (fp16 as
    stored) and its normalisation, whatever --model.* says; a checkpoint of another conditioning
    is refused."""
    prior, path, corpus, enc = tiny_prior
    quiet = lambda *a: None  # noqa: E731
    other = MDMConfig(nfeats=FDIM, latent_dim=16, ff_size=32, num_layers=1, num_heads=2, text_dim=8)
    tuned = train_prior(
        corpus,
        str(tmp_path / "ft.pt"),
        other,
        TrainConfig(steps=2, batch=4, min_len=8, lr=1e-12, warmup=0, init=path),
        text_encoder=enc,
        progress=False,
        log=quiet,
    )
    stored = MotionPrior.load(path, text_encoder=enc)
    assert tuned.model.cfg == stored.model.cfg
    for (k, v), w in zip(tuned.model.state_dict().items(), stored.model.state_dict().values()):
        torch.testing.assert_close(v, w, atol=1e-6, rtol=0, msg=k)
    assert torch.equal(tuned.mean, stored.mean) and torch.equal(tuned.std, stored.std)
    with pytest.raises(PriorError, match="root conditioning"):
        train_prior(
            corpus,
            str(tmp_path / "x.pt"),
            None,
            TrainConfig(steps=1, batch=4, min_len=8, init=path, p_known=0.0),
            text_encoder=enc,
            progress=False,
            log=quiet,
        )


def test_autoguided_prior_round_trip_and_training_keeps_its_guide_across_resume(tiny_prior, tmp_path):
    """train-prior keeps the EMA at ``guide_at`` of the run as autoguidance's weaker network; the
    checkpoint carries it and its weight; x̂0 = bad + w (good - bad); an interrupted run resumes
    to the same guide and weights."""
    from mi_msdi.prior.denoiser import AutoGuided

    _, _, corpus, enc = tiny_prior
    cfg = MDMConfig(nfeats=FDIM, latent_dim=32, ff_size=64, num_layers=1, num_heads=2, text_dim=8)
    tc = TrainConfig(steps=6, batch=4, min_len=8, guide_at=1 / 3, guide_weight=2.5, log_every=4)
    quiet = lambda *a: None  # noqa: E731
    whole = train_prior(
        corpus, str(tmp_path / "a.pt"), cfg, tc, text_encoder=enc, progress=False, log=quiet, checkpoint_every=3
    )

    class Stop(Exception):
        pass

    def stop_at_step_4(msg):
        if "step 4/" in msg:
            raise Stop

    with pytest.raises(Stop):  # killed after the step-3 checkpoint
        train_prior(
            corpus,
            str(tmp_path / "b.pt"),
            cfg,
            tc,
            text_encoder=enc,
            progress=False,
            log=stop_at_step_4,
            checkpoint_every=3,
        )
    resumed = train_prior(
        corpus, str(tmp_path / "b.pt"), cfg, tc, text_encoder=enc, progress=False, log=quiet, checkpoint_every=3
    )
    for a, b in ((whole.model, resumed.model), (whole.guide, resumed.guide)):
        for (k, v), w in zip(a.state_dict().items(), b.state_dict().values()):
            assert torch.equal(v, w), k
    assert not torch.equal(
        whole.guide.mdm.output_process.poseFinal.weight, whole.model.mdm.output_process.poseFinal.weight
    )

    again = MotionPrior.load(str(tmp_path / "a.pt"), text_encoder=enc)
    assert again.guide_weight == 2.5 and isinstance(again.net, AutoGuided)
    x, t = torch.randn(2, 8, FDIM), torch.tensor([10, 700])
    e = enc(["a person walks forward"] * 2)
    good, bad = again.model(x, t, e), again.guide(x, t, e)
    torch.testing.assert_close(again.net(x, t, e), bad + 2.5 * (good - bad))
    torch.testing.assert_close(again.denoise(x, t, e, guidance=1.0), bad + 2.5 * (good - bad))
    torch.testing.assert_close(whole.denoise(x, t, e), again.denoise(x, t, e), atol=5e-3, rtol=1e-2)  # fp16 storage
    off = MotionPrior.load(str(tmp_path / "a.pt"), text_encoder=enc, guide_weight=1.0)
    assert off.net is off.model
    with pytest.raises(PriorError, match="guide_weight = 0.5"):
        MotionPrior.load(str(tmp_path / "a.pt"), text_encoder=enc, guide_weight=0.5)
    plain = train_prior(
        corpus,
        str(tmp_path / "c.pt"),
        cfg,
        TrainConfig(steps=2, batch=4, min_len=8, guide_at=0),
        text_encoder=enc,
        progress=False,
        log=quiet,
    )
    assert plain.guide is None and MotionPrior.load(str(tmp_path / "c.pt"), text_encoder=enc).guide is None
    with pytest.raises(PriorError, match="guide_at = 1.0"):
        train_prior(
            corpus,
            str(tmp_path / "d.pt"),
            cfg,
            TrainConfig(steps=2, guide_at=1.0),
            text_encoder=enc,
            progress=False,
            log=quiet,
        )


def assert_differs(a, b):
    assert (a - b).abs().max() > 1e-4


def test_high_noise_expert_trains_above_its_timestep_and_keeps_the_network_below(tiny_prior, tmp_path):
    """train-prior --expert-from: the output holds --init's networks unchanged (fp16 as stored)
    for t < t_from and this run's for t >= t_from (TimestepExperts; the expert without a guide and
    without classifier-free guidance); a batch of mixed timesteps is split per item; the
    checkpoint round-trips; an expert is refused without --init, beside --high-noise-share and in a
    damaged checkpoint."""
    from mi_msdi.prior.diffusion import guided_x0
    from mi_msdi.prior.denoiser import TimestepExperts

    prior, path, corpus, enc = tiny_prior
    quiet = lambda *a: None  # noqa: E731
    tc = TrainConfig(steps=4, batch=4, min_len=8, init=path, expert_from=0.5, guide_at=0.5, lr=1e-2, warmup=0)
    out = train_prior(corpus, str(tmp_path / "e.pt"), None, tc, text_encoder=enc, progress=False, log=quiet)
    stored = MotionPrior.load(path, text_encoder=enc)
    again = MotionPrior.load(str(tmp_path / "e.pt"), text_encoder=enc)
    assert out.expert.t_from == again.expert.t_from == 500 and again.info["expert_from_t"] == 500
    for a, b in ((again.model, stored.model), (again.guide, stored.guide)):  # the network below: untouched
        for (k, v), w in zip(a.state_dict().items(), b.state_dict().values()):
            assert torch.equal(v, w), k
    assert not torch.equal(
        again.expert.model.mdm.output_process.poseFinal.weight, stored.model.mdm.output_process.poseFinal.weight
    )  # the expert learnt
    net = again.net
    assert isinstance(net, TimestepExperts) and net.root_known == stored.model.root_known
    x, e = torch.randn(4, 8, FDIM), enc(["a person walks forward"] * 4)
    t = torch.tensor([10, 700, 499, 500])
    mixed = net(x, t, e)
    low, high = stored.net(x, t, e), again._guided(again.expert.model, again.expert.guide)(x, t, e)
    torch.testing.assert_close(mixed[[0, 2]], low[[0, 2]])
    torch.testing.assert_close(mixed[[1, 3]], high[[1, 3]])
    assert again.expert.guide is None and not again.expert.guided
    # classifier-free guidance acts below t_from only (guided_high: everywhere)
    for guided in (False, True):
        n = TimestepExperts(stored.net, again.expert.model, 500, guided_high=guided)
        cfg, plain = guided_x0(n, x, t, e, 2.5), n(x, t, e)
        if guided:
            assert_differs(cfg[[1, 3]], plain[[1, 3]])
        else:
            torch.testing.assert_close(cfg[[1, 3]], plain[[1, 3]])
        assert_differs(cfg[[0, 2]], plain[[0, 2]])
    assert again.sample_features("a person walks forward", frames=8, steps=4).shape == (1, 8, FDIM)
    # an expert of an expert prior starts from its expert; a plain fine-tune keeps the expert
    kept = train_prior(
        corpus,
        str(tmp_path / "k.pt"),
        None,
        TrainConfig(steps=1, batch=4, min_len=8, lr=1e-12, warmup=0, init=str(tmp_path / "e.pt")),
        text_encoder=enc,
        progress=False,
        log=quiet,
    )
    assert kept.expert is not None and kept.expert.t_from == 500
    for bad, match in (
        (dict(expert_from=0.5), "give --init"),
        (dict(expert_from=0.5, init=path, high_noise_share=0.5), "both set"),
        (dict(expert_from=1.0, init=path), "expert_from = 1.0"),
    ):
        with pytest.raises(PriorError, match=match):
            TrainConfig(**bad)
    ck = torch.load(str(tmp_path / "e.pt"), weights_only=True)
    for damage, match in (
        ({"t_from": "500", "net": ck["expert"]["net"]}, "'expert' entry"),
        ({"t_from": 500, "net": ck["expert"]["net"], "guided": "yes"}, "'guided'"),
        ({"t_from": 0, "net": ck["expert"]["net"]}, "'expert' entry"),
        ({"t_from": 500, "net": {"config": 1}}, "high-noise expert"),
    ):
        torch.save({**ck, "expert": damage}, str(tmp_path / "d.pt"))
        with pytest.raises(PriorError, match=match):
            MotionPrior.load(str(tmp_path / "d.pt"), text_encoder=enc)


def test_geometric_losses_vanish_on_the_target_and_see_sliding_feet(tiny_prior):
    from mi_msdi.body import features as hml
    from mi_msdi.prior.prior import geometric_losses

    prior, _, corpus, _ = tiny_prior
    f = torch.from_numpy(np.load(corpus)["F"][:2])
    x = prior.normalise(f)
    valid = torch.ones(2, f.shape[1], dtype=torch.bool)
    zero = geometric_losses(x, x, valid, prior.mean, prior.std)
    assert zero["pos"] < 1e-10 and zero["vel"] < 1e-10  # fc is the data's own foot speed in contact
    slide = f.clone()
    slide[..., hml.CONTACTS] = 1.0  # every foot in contact ...
    moved = slide.clone()
    moved[..., 1:3] += 0.05  # ... while the root slides 5 cm a frame more than the data
    ref = geometric_losses(prior.normalise(slide), prior.normalise(slide), valid, prior.mean, prior.std)
    geo = geometric_losses(prior.normalise(moved), prior.normalise(slide), valid, prior.mean, prior.std)
    assert geo["fc"] > ref["fc"] + 1e-3 and geo["vel"] > 1e-3
    assert geo["pos"] < 1e-8  # root-relative positions unchanged


def test_msds_gradient_is_w_times_x_minus_x0_through_the_features(tiny_prior, mannequin):
    """The gradient reaching X is w(t) (x - x̂0) through the features' Jacobian, with x̂0's feet
    in contact held (``hold_feet``) or not."""
    from mi_msdi.prior.contact import FootHold, hold_feet

    prior, _, _, enc = tiny_prior
    assert prior.model.root_known
    for weighting, cond, hold in (("sds", True, 0.04), ("uniform", False, 0.0)):
        guide = MSDS(
            prior,
            MSDSConfig(weighting=weighting, guidance=2.5, grad_clip=1e9, condition_root=cond, hold_feet=hold),
            mannequin,
        )
        X = Motion.rest(20, transl=(0, 0.9, 0)).X + 0.05 * torch.randn(20, DIM)
        X.requires_grad_(True)
        t = torch.tensor([300])
        noise = torch.randn(1, 20, FDIM)
        emb = enc(["a person walks forward"])
        out = guide(X, emb, t=t, noise=noise)
        out["loss"].backward()
        x = prior.features(X, mannequin)[None]  # an independent pass: x(X) and its Jacobian
        with torch.no_grad():
            x_t = prior.schedule.q_sample(x, t, noise)
            known = torch.tensor([1.0, 1.0, 1.0, 0.0]).expand(1, 20, 4)  # root velocities given clean
            x0 = prior.denoise(x_t, t, emb, 2.5, root=(x[..., :4], known) if cond else None)
            if hold:
                f = prior.denormalise(x0)
                c = FootHold(hold, prior.foot_rest_heights(mannequin)).contacts(f)
                assert c.any()
                x0 = prior.normalise(hold_feet(f, c))
            w = WEIGHTINGS[weighting](prior.schedule.abar(t))
        (expected,) = torch.autograd.grad(x, X, grad_outputs=(w * (x - x0)).detach())
        torch.testing.assert_close(X.grad, expected, atol=1e-5, rtol=1e-4)
        assert out["t"].item() == 300 and out["grad_norm"] > 0


def test_msds_t_annealing_and_config_errors(tiny_prior):
    prior = tiny_prior[0]
    g = MSDS(prior, MSDSConfig(t_range=(0.02, 0.98), t_range_end=(0.02, 0.5)))
    assert g.t_bounds(0.0)[1] > g.t_bounds(1.0)[1] == int(0.5 * 999)
    with pytest.raises(ValueError, match="weighting"):
        MSDSConfig(weighting="nope")


def test_root_control_imposes_the_planned_path(tiny_prior):
    from mi_msdi.body.features import recover_root, root_heading
    from mi_msdi.prior.prior import RootControl

    prior, _, _, enc = tiny_prior
    T = 20
    s = torch.linspace(0, 2.0, T)
    path = torch.stack([0.3 * torch.sin(s * 1.5), torch.full((T,), 0.9), s], 1)  # 2 m along a curve
    d = torch.gradient(path[:, [0, 2]], dim=0)[0]
    heading = torch.atan2(d[:, 0], d[:, 1])
    ctrl = RootControl.from_path(path.numpy(), heading.numpy())
    f = prior.sample_features("a person walks forward", frames=T, n=2, steps=10, control=ctrl)
    theta, root = recover_root(f)
    frame = root_heading(heading.double()).float()  # the root frame: the facing smoothed as the features smooth it
    assert RootControl.start_heading(heading.numpy()) == pytest.approx(float(frame[0]), abs=1e-6)
    rel = path - path[:1] * torch.tensor([1.0, 0.0, 1.0])  # the features start at the path's start
    c, s0 = math.cos(-frame[0]), math.sin(-frame[0])
    R = torch.tensor([[c, 0, s0], [0, 1, 0], [-s0, 0, c]], dtype=torch.float32)
    canon = rel @ R.T  # ... facing +Z
    assert (root[..., [0, 2]] - canon[None, :, [0, 2]]).abs().max() < 1e-4
    assert (theta - (frame - frame[0])[None]).abs().max() < 1e-4


def test_root_control_of_a_real_turn_is_its_own_root_features():
    """A captured turn (154 degrees) given as its pelvis path and its body's unsmoothed facing gives
    the root channels its features hold: the plan's facing is turned into the features' smoothed
    root frame as HumanML3D smooths it (a facing imposed as the root frame itself is 10+ degrees off)."""
    import os

    from mi_msdi.body import features as hml
    from mi_msdi.body.features import root_heading
    from mi_msdi.body.models import MannequinBody
    from mi_msdi.prior.prior import RootControl, default_checkpoint

    ref = np.load(os.path.join(os.path.dirname(default_checkpoint()), "prior_eval_windows.npz"))
    X, body = torch.from_numpy(ref["X"][6]).double(), MannequinBody()
    with torch.no_grad():
        J = joint_positions(X, body).double()
        f = hml.motion_to_features(X, body)
    facing = hml.heading_angle(J, sigma=0.0)
    assert np.ptp(np.unwrap(facing.numpy())) > math.radians(120)
    c = RootControl.from_path(J[:, 0].numpy(), facing.numpy())
    # (HumanML3D weighs each frame's forward vector by its across vector's horizontal share, which a
    # plan's facing does not have: 1e-3 rad a frame, 0.6 degrees of smoothed heading, on this clip)
    assert torch.allclose(c.value[:-1, :3], f[:-1, hml.ROOT][:, :3].float(), atol=1e-3)  # turn rate, velocity
    assert torch.allclose(c.value[:, 3], f[:, hml.ROOT][:, 3].float(), atol=1e-5)  # height
    unsmoothed = -0.5 * hml._wrap(facing[1:] - facing[:-1])  # the turn rate the facing itself would impose
    assert (unsmoothed - f[:-1, hml.ROOT][:, 0]).abs().max() > 10 * (
        c.value[:-1, 0] - f[:-1, hml.ROOT][:, 0]
    ).abs().max()
    assert np.degrees((root_heading(facing) - facing).abs().max()) > 10


def test_windowed_sampling_covers_long_plans_with_continuous_seams(tiny_prior):
    prior = tiny_prior[0]
    n = 3 * prior.max_len + 7
    f = prior.sample_features("a person walks forward", frames=n, steps=4, overlap=6)
    assert f.shape == (1, n, FDIM) and torch.isfinite(f).all()
    with pytest.raises(PriorError, match="overlap"):
        prior.sample_features("a person walks forward", frames=n, steps=2, overlap=prior.max_len)


def test_guidance_is_applied_only_at_the_timesteps_asked_for():
    """guidance_max_t: classifier-free guidance (a doubled batch: with and without the text) only at
    t <= it; above it the network is called once, with the text."""
    from mi_msdi.prior.diffusion import Schedule, sample
    from mi_msdi.prior.stages import StagedDenoiser, stage_windows

    calls = []

    def net(x, t, text=None, uncond=None):
        calls.append((int(t[0]), x.shape[0], uncond is not None))
        return torch.zeros_like(x)

    sample(net, Schedule.cosine(1000), (2, 8, 3), torch.ones(2, 4), guidance=2.5, steps=10, guidance_max_t=500)
    assert calls and all((b == 4) == (t <= 500) and u == (t <= 500) for t, b, u in calls)
    assert {t <= 500 for t, _, _ in calls} == {True, False}
    calls.clear()
    windows, margin = stage_windows([0, 4], 8, 8, min_len=4, margin=1)
    staged = StagedDenoiser(lambda a, b: net, windows, [torch.ones(2, 4), -torch.ones(2, 4)], 8, 2.5, margin, 500)
    sample(staged, Schedule.cosine(1000), (2, 8, 3), None, steps=10)
    assert all((b == 4) == (t <= 500) for t, b, _ in calls) and len(calls) == 10 * len(windows)
    with pytest.raises(PriorError, match="guidance_max_t"):
        SampleOptions(guidance_max_t=1000)


def test_ddpm_and_ddim_samplers_run(tiny_prior):
    prior = tiny_prior[0]
    a = prior.sample_features("a person stands still", frames=12, steps=8, eta=0.0, seed=1)
    b = prior.sample_features("a person stands still", frames=12, steps=8, eta=0.0, seed=1)
    c = prior.sample_features("a person stands still", frames=12, steps=8, eta=1.0, seed=1)
    assert torch.equal(a, b) and not torch.equal(a, c) and torch.isfinite(c).all()


# ---------------------------------------------------------------------------------------------
# retargeting
# ---------------------------------------------------------------------------------------------


def _bone_dirs(J):
    return {
        j: (J[:, c] - J[:, j]) / np.linalg.norm(J[:, c] - J[:, j], axis=-1, keepdims=True) for j, c in CHILD.items()
    }


def test_retarget_round_trip_on_a_known_motion(mannequin):
    """Joint positions of a known motion, seen by a smaller skeleton turned by 90 deg, retarget
    back: bone directions match, bone lengths are SMPL-X's, and the feet are on the floor."""
    from mi_msdi.pipeline.demo import demo_motion
    from mi_msdi.corpus.build import positions_to_motion

    m = demo_motion(40, mannequin.floor_offset())
    J = joint_positions(m.X, mannequin).numpy()
    yaw = np.radians(90)
    Ry = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
    P = (J * 0.8) @ Ry.T + np.array([2.0, 0.0, -1.0])
    out = positions_to_motion(P, 20.0, mannequin)
    J2 = joint_positions(out.X, mannequin).numpy()
    src, dst = _bone_dirs(P), _bone_dirs(J2)
    for j in CHILD:
        if j == 0:
            continue  # the pelvis frame follows pelvis->spine3, not pelvis->spine1
        angle = np.degrees(np.arccos(np.clip((src[j] * dst[j]).sum(-1), -1, 1)))
        assert angle.max() < 0.5, (j, angle.max())
    rest = mannequin.rest_joints()[:22].numpy()
    for j in range(1, 22):
        p = PARENTS22[j]
        np.testing.assert_allclose(
            np.linalg.norm(J2[:, j] - J2[:, p], axis=-1), np.linalg.norm(rest[j] - rest[p]), atol=1e-4
        )
    low = np.minimum(J2[:, 10, 1], J2[:, 11, 1])
    rest_foot = float(np.minimum(rest[10, 1], rest[11, 1]) - mannequin.rest_vertices()[:, 1].min())
    assert abs(np.percentile(low, 5) - rest_foot) < 1e-3  # standing feet at their rest height


def test_retarget_deepmimic_walk(mannequin):
    pytest.importorskip("pybullet_data", reason="the DeepMimic clips ship with pybullet (extra 'corpus')")
    from mi_msdi.corpus.build import canonicalise, positions_to_motion
    from mi_msdi.corpus.sources import find_pybullet_motions, read_deepmimic

    P, fps = read_deepmimic(os.path.join(find_pybullet_motions(), "humanoid3d_walk.txt"))
    assert fps == pytest.approx(30, abs=0.1)
    m = positions_to_motion(P, fps, mannequin)
    X = canonicalise(m.X, mannequin)
    J = joint_positions(X, mannequin).numpy()
    assert abs(J[0, 0, 0]) < 1e-5 and abs(J[0, 0, 2]) < 1e-5
    assert J[-1, 0, 2] > 0.8  # walks forward (+Z) about 0.9 m in 1.3 s
    feet = np.minimum(J[:, 10, 1], J[:, 11, 1])
    assert feet.min() > -0.02 and feet.max() < 0.1  # one foot is always near the floor
    assert 0.8 < J[:, 0, 1].mean() < 1.1  # pelvis height of a standing adult


@pytest.mark.integration
def test_shipped_prior_loads_and_beats_corruptions():
    """The committed checkpoint: real windows denoise better than corrupted ones (small eval)."""
    path = default_checkpoint()
    assert os.path.isfile(path), "mi_msdi/data/prior.pt must ship with the package"
    prior = MotionPrior.load(path)
    assert os.path.getsize(path) <= 25 * 2**20
    from mi_msdi.pipeline.eval_prior import corrupt, denoising_error

    body_X = prior.sample(["a person walks forward", "a person stands still"], frames=80, steps=20, seed=0)
    assert torch.isfinite(body_X).all() and body_X.shape == (2, 80, DIM)
    assert prior.max_len == 196 and prior.layout == "hml263"
    ref = np.load(os.path.join(os.path.dirname(path), "prior_eval_windows.npz"))
    X = torch.from_numpy(ref["X"])
    texts = [str(t) for t in ref["texts"]]
    clean = denoising_error(prior, X, texts, ts=(50, 200))
    for kind in ("jitter", "frozen"):
        bad = denoising_error(prior, torch.stack([corrupt(x, kind, i) for i, x in enumerate(X)]), texts, ts=(50, 200))
        assert all(bad[t] > clean[t] for t in clean), (kind, clean, bad)


@pytest.mark.integration
def test_shipped_prior_sits_down_and_stands_up_on_its_own(mannequin):
    """The prior alone, as `mi-msdi sample PROMPT --frames 120 --seed S` draws it (seeds 0 and 1):
    a sit-down starts standing and ends with the pelvis at least 0.3 m lower, a stand-up the other
    way round (issue #37's bars; the high-noise expert sets that course, bench/RESULTS.md)."""
    prior = MotionPrior.load(default_checkpoint())
    for text, sign in (("a person sits down on a chair", -1), ("a person stands up from a chair", 1)):
        for seed in (0, 1):
            X = prior.sample(text, 120, seed=seed, body=mannequin, hold_feet=SampleOptions.hold_feet)[0]
            pelvis = joint_positions(X, mannequin)[:, 0, 1]
            change = float(pelvis[-10:].mean() - pelvis[:10].mean()) * sign
            assert change >= 0.3, (text, seed, change)


@pytest.mark.integration
def test_shipped_prior_steps_faster_when_the_imposed_root_moves_faster(mannequin):
    """Trajectory control conditions the legs on the root: on a straight line at 0.6 and 1.2
    m/s (root channels imposed at every step, stance feet held: ``HOLD_FEET``) the step rate
    rises and the stance foot does not slide (OmniControl skating; without the hold the cadence
    stays at 1.5 steps/s and the skating is 0.41-0.48, bench/RESULTS.md)."""
    from mi_msdi.body import features as hml
    from mi_msdi.metrics.evaluate import gait_figures
    from mi_msdi.prior.contact import FootHold
    from mi_msdi.prior.prior import HOLD_FEET, RootControl

    prior = MotionPrior.load(default_checkpoint())
    hold = FootHold(HOLD_FEET, prior.foot_rest_heights(mannequin))
    rate, skate = {}, {}
    for v in (0.6, 1.2):
        f = prior.sample_features(
            "a person walks forward", 120, n=4, seed=1, control=RootControl.line(120, v), hold=hold
        )
        # decoded as `prior.decode` and bench/gait.py do (60 fitting iterations): at 30 the fit of
        # the rotations to the joints is not converged and its foot error alone reads as skating
        # (0.14-0.19 at 1.2 m/s against 0.02-0.05 at 60, the sixteenth session's prior)
        figs = [gait_figures(hml.features_to_motion(fi, mannequin, fit_iters=60), mannequin) for fi in f]
        rate[v] = float(np.median([g["steps_per_s"] for g in figs]))
        skate[v] = float(np.median([g["skating_omnicontrol"] for g in figs]))
    assert 0.5 <= rate[0.6] and rate[1.2] <= 3.0 and rate[1.2] >= rate[0.6] + 0.2, rate
    assert max(skate.values()) <= 0.10, skate  # the target for root-imposed lines


@pytest.mark.integration
def test_shipped_prior_msds_repair_on_a_held_out_window(mannequin):
    """MSDS alone (root held) on a jittered held-out walk: closer to the clean walk, far less
    jerky, not frozen."""
    from mi_msdi.metrics import motion as M
    from mi_msdi.pipeline.eval_prior import corrupt, msds_repair

    prior = MotionPrior.load()
    ref = np.load(os.path.join(os.path.dirname(default_checkpoint()), "prior_eval_windows.npz"))
    x0 = torch.from_numpy(ref["X"][0])
    bad = corrupt(x0, "jitter")
    fixed = msds_repair(prior, bad, str(ref["texts"][0]), steps=60)
    J = lambda Y: joint_positions(Y, mannequin)  # noqa: E731
    with torch.no_grad():
        assert (J(fixed) - J(x0)).norm(dim=-1).mean() < (J(bad) - J(x0)).norm(dim=-1).mean()
        assert M.jerk(J(fixed)) < 0.2 * M.jerk(J(bad))
        assert M.pose_variation(fixed) > 0.2 * M.pose_variation(x0)


@pytest.mark.parametrize("speed,said", [(0.5, "slowly"), (1.1, "plain"), (1.7, "fast")])
def test_walk_captions_say_the_pace_and_the_plain_caption_means_a_normal_one(mannequin, speed, said):
    """A body carried forward (+Z, its facing) at a walking speed: a slow walk is captioned
    "slowly" only, so that "a person walks forward" means a normal pace; a fast one keeps the
    plain caption too."""
    from mi_msdi.corpus.build import describe

    n = 60
    t = np.arange(n) / 20.0
    trans = np.stack([np.zeros(n), np.full(n, mannequin.floor_offset()), speed * t], 1)
    X = X_from_axis_angle(trans, np.zeros((n, 3)), np.zeros((n, 63)))
    stand = float(joint_positions(X[:1], mannequin)[0, 0, 1])
    texts = describe(X, mannequin, stand)
    assert all("walks" in s for s in texts), texts
    assert ("a person walks forward" in texts) == (said != "slowly"), texts
    assert all("slowly" in s for s in texts) == (said == "slowly"), texts
    assert ("fast" in texts[0]) == (said == "fast"), texts


def test_captures_are_cut_where_they_stop_or_change_pace_before_they_are_segmented(mannequin):
    """activity_pieces of a body carried forward: 4 s standing, 6 s at 0.5 m/s, 6 s at 1.1 m/s
    with a 1 s stop in it, 4 s standing -> four pieces cut within a second of the changes of pace
    (the short stop stays in its walk), each piece's mean speed in one band."""
    from mi_msdi.corpus.build import SLOW_WALK, STILL_SPEED, activity_pieces

    v = np.concatenate(
        [np.zeros(80), np.full(120, 0.5), np.full(60, 1.1), np.zeros(20), np.full(40, 1.1), np.zeros(80)]
    )
    z = np.concatenate([[0.0], np.cumsum(v[1:]) / 20.0])
    n = len(v)
    trans = np.stack([np.zeros(n), np.full(n, mannequin.floor_offset()), z], 1)
    X = X_from_axis_angle(trans, np.zeros((n, 3)), np.zeros((n, 63)))
    pieces = activity_pieces(X, mannequin, min_len=40)
    assert len(pieces) == 4 and pieces[0][0] == 0 and pieces[-1][1] == n, pieces
    assert all(b == c for (_, b), (c, _) in zip(pieces[:-1], pieces[1:]))  # contiguous
    assert all(abs(p[1] - t) <= 20 for p, t in zip(pieces[:3], (80, 200, 320))), pieces
    speed = [float(v[a + 1 : b].mean()) for a, b in pieces]
    assert (
        speed[0] < STILL_SPEED
        and STILL_SPEED < speed[1] < SLOW_WALK
        and speed[2] > SLOW_WALK
        and speed[3] < STILL_SPEED
    ), speed


def test_captures_are_cut_where_they_turn_from_walking_forward_to_backwards_or_sideways(mannequin):
    """A body facing +Z that walks forward 5 s at 1.1 m/s, backwards 5 s at 0.6 m/s, to its left
    5 s and forward again 5 s: four pieces cut within a second of the changes of direction, and each
    described by its own direction (before, one 10-s segment of it was "walks forward")."""
    from mi_msdi.corpus.build import activity_pieces, describe

    n = 100
    legs = [(0.0, 1.1), (0.0, -0.6), (0.9, 0.0), (0.0, 1.1)]  # (x, z) velocity, m/s; +X is the body's left
    vel = np.concatenate([np.tile(v, (n, 1)) for v in legs])
    xz = np.concatenate([[[0.0, 0.0]], np.cumsum(vel[1:], 0) / 20.0])
    N = len(xz)
    trans = np.stack([xz[:, 0], np.full(N, mannequin.floor_offset()), xz[:, 1]], 1)
    X = X_from_axis_angle(trans, np.zeros((N, 3)), np.zeros((N, 63)))
    pieces = activity_pieces(X, mannequin, min_len=40)
    assert len(pieces) == 4 and pieces[0][0] == 0 and pieces[-1][1] == N, pieces
    assert all(abs(p[1] - t) <= 20 for p, t in zip(pieces[:3], (100, 200, 300))), pieces
    stand = float(joint_positions(X[:1], mannequin)[0, 0, 1])
    said = [describe(X[a + 10 : b - 10], mannequin, stand)[0] for a, b in pieces]
    assert said == [
        "a person walks forward",
        "a person walks backwards slowly",
        "a person walks sideways to the left",
        "a person walks forward",
    ], said
    whole = describe(X[:200], mannequin, stand)[0]  # the mean direction of forward + backwards
    assert "backwards" not in whole, whole


def test_a_walk_that_keeps_changing_direction_is_captioned_as_wandering_not_as_walking_forward(mannequin):
    """A body facing +Z that steps forward 2 s at 1.0 m/s, then backwards or sideways 1.5 s, over
    and over (its mean direction is forward): with ``wander`` it "wanders about"; without, it
    "walks forward" (the old caption); a walk straight ahead stays "walks forward" either way."""
    from mi_msdi.corpus.build import describe

    cycle = [
        np.tile([0.0, 1.0], (40, 1)),
        np.tile([0.0, -0.7], (30, 1)),
        np.tile([0.0, 1.0], (40, 1)),
        np.tile([0.8, 0.0], (30, 1)),
    ]
    vel = np.concatenate(cycle * 2)  # (x, z) m/s; +X is the body's left
    xz = np.concatenate([[[0.0, 0.0]], np.cumsum(vel[1:], 0) / 20.0])
    N = len(xz)
    X = X_from_axis_angle(
        np.stack([xz[:, 0], np.full(N, mannequin.floor_offset()), xz[:, 1]], 1), np.zeros((N, 3)), np.zeros((N, 63))
    )
    stand = float(joint_positions(X[:1], mannequin)[0, 0, 1])
    assert describe(X, mannequin, stand, wander=True)[0] == "a person wanders about"
    assert "forward" in describe(X, mannequin, stand)[0]
    straight = X_from_axis_angle(
        np.stack([np.zeros(N), np.full(N, mannequin.floor_offset()), np.arange(N) / 20.0], 1),
        np.zeros((N, 3)),
        np.zeros((N, 63)),
    )
    assert describe(straight, mannequin, stand, wander=True)[0] == "a person walks forward"


def test_a_time_budget_cuts_the_steps_to_what_fits_and_a_resume_keeps_the_cut(tiny_prior, tmp_path):
    """fit_budget's arithmetic; a run whose warm-up shows it cannot finish in --minutes is cut
    there (logged, the checkpoint's steps say so) and resumes with the cut; --minutes 0 runs all."""
    from mi_msdi.prior.prior import fit_budget

    cfg = TrainConfig(steps=10000, warmup=200, minutes=55)
    assert fit_budget(cfg, 200, 80.0).steps == 8250  # 0.4 s a step: 3300 s / 0.4
    assert fit_budget(cfg, 200, 40.0).steps == 10000  # 0.2 s a step: all fit
    assert fit_budget(replace(cfg, minutes=0), 200, 800.0).steps == 10000
    assert fit_budget(cfg, 200, 1e6).steps == 201  # never below the warm-up
    _, _, corpus, enc = tiny_prior
    mcfg = MDMConfig(nfeats=FDIM, latent_dim=32, ff_size=64, num_layers=1, num_heads=2, text_dim=8)
    lines = []
    tc = TrainConfig(steps=40, batch=2, min_len=8, warmup=3, minutes=1e-6, log_every=1)
    cut = train_prior(corpus, str(tmp_path / "cut.pt"), mcfg, tc, text_encoder=enc, progress=False, log=lines.append)
    assert cut.info["steps"] == 4 and len(cut.info["history"]) == 4
    assert any("4 of 40 steps fit in --minutes 1e-06" in m for m in lines)

    class Stop(Exception):
        pass

    def stop_at_step_4(msg):
        if "step 4/" in msg:
            raise Stop

    with pytest.raises(Stop):  # killed after the step-3 checkpoint, which carries the cut
        train_prior(
            corpus,
            str(tmp_path / "b.pt"),
            mcfg,
            tc,
            text_encoder=enc,
            progress=False,
            log=stop_at_step_4,
            checkpoint_every=3,
        )
    resumed = train_prior(
        corpus,
        str(tmp_path / "b.pt"),
        mcfg,
        tc,
        text_encoder=enc,
        progress=False,
        log=lambda *a: None,
        checkpoint_every=3,
    )
    assert resumed.info["steps"] == 4  # not the 40 asked: the resumed run is past the warm-up that measured the pace
    full = train_prior(
        corpus,
        str(tmp_path / "full.pt"),
        mcfg,
        replace(tc, steps=6, minutes=0),
        text_encoder=enc,
        progress=False,
        log=lambda *a: None,
    )
    assert full.info["steps"] == 6


def test_activity_table_rows_are_finite_and_floor_is_real_vs_real(tiny_prior, tmp_path):
    from mi_msdi.pipeline.eval_prior import activity_table, format_activity_table

    prior, _, corpus, _ = tiny_prior
    d = dict(np.load(corpus))
    d["activity"] = np.array(["walk" if "walks" in t else "other" for t in d["texts"]])
    path = str(tmp_path / "labelled.npz")
    np.savez(path, **d)
    rows = activity_table(prior, path, samples=2, steps=2, activities=("walk", "sit"))
    assert [r["activity"] for r in rows] == ["walk"]  # no held-out sit segments: no row
    r = rows[0]
    assert np.isfinite(r["fd"]) and r["fd_floor"] > 0 and r["samples"] == 2
    assert set(r["pose"]) == {"elbow_flexion_median", "upper_arm_p95", "twist_p95", "hip_yaw_step_max"}
    assert "| walk |" in format_activity_table(rows)
    with pytest.raises(ValueError, match="no activity labels"):
        activity_table(prior, corpus)


def test_matched_floor_measures_real_vs_real_at_the_samples_count():
    """Motions drawn from the real distribution itself score about 1 against the floor measured at
    their own count, while a floor from many more windows would call them about twice as far."""
    from mi_msdi.metrics.motion import frechet_distance
    from mi_msdi.pipeline.eval_prior import matched_floor

    rng = np.random.default_rng(0)
    A = rng.normal(size=(24, 24)) / 5
    windows = [
        rng.normal(size=(12, 24)) @ A + rng.normal(size=24) for _ in range(400)
    ]  # per-window offsets: frames correlate
    frames_of = lambda idx: np.concatenate([windows[i] for i in idx])  # noqa: E731
    train, held, gen = np.arange(0, 300), np.arange(300, 332), np.arange(332, 340)
    real_h = frames_of(held)
    fd = frechet_distance(frames_of(gen), real_h)
    small, std = matched_floor(frames_of, train, real_h, len(gen), rng, draws=8)
    large, _ = matched_floor(frames_of, train, real_h, 256, rng, draws=2)
    assert 0.6 < fd / small < 1.5 and std > 0
    assert small > 1.5 * large  # the count alone, not the distributions, doubles the distance
    assert (
        matched_floor(frames_of, train[:5], real_h, 8, rng)[1] == 0.0
    )  # fewer windows than asked: all of them, every draw


def test_draw_weights_balance_captions_and_activities_with_a_floor():
    from mi_msdi.prior.prior import TrainConfig, draw_weights

    texts = [["a walks"]] * 300 + [["b sits"]] * 20 + [["c runs"]] * 2
    acts = ["walk"] * 300 + ["sit"] * 20 + ["run"] * 2
    share = lambda w, a: float(w[[i for i, x in enumerate(acts) if x == a]].sum() / w.sum())  # noqa: E731
    w = draw_weights(texts, acts, TrainConfig(balance=0.0, balance_activity=0.0))
    assert torch.allclose(w, torch.ones(len(texts), dtype=torch.float64))  # uniform
    w = draw_weights(texts, acts, TrainConfig(balance=0.0, balance_activity=1.0, activity_floor=1))
    assert share(w, "walk") == pytest.approx(1 / 3) and share(w, "run") == pytest.approx(1 / 3)  # each activity alike
    w = draw_weights(texts, acts, TrainConfig(balance=0.0, balance_activity=1.0, activity_floor=100))
    # two run windows count as 100: drawn 2/100 as often as a whole activity, not as often as 300 walks
    assert share(w, "run") == pytest.approx(0.02 / (1 + 0.2 + 0.02)) and share(w, "sit") == pytest.approx(0.2 / 1.22)
    w = draw_weights(texts, None, TrainConfig(balance=1.0))  # no activity labels: by first caption only
    assert share(w, "walk") == pytest.approx(1 / 3)


def test_a_windows_kept_prefix_is_inpainted_with_its_own_values_under_a_soft_mask(monkeypatch):
    """Sampling in windows keeps the previous window's frames as known features released over the
    overlap by a soft mask: the inpainting target there must be those features (the mask weighs
    them); scaling the features by the mask pulled every joint toward the root, a crouch at each seam."""
    import mi_msdi.prior.prior as P

    prior = P.MotionPrior.load()
    seen = {}

    def fake_sample(net, schedule, shape, emb, inpaint=None, **kw):
        seen["inpaint"] = inpaint
        return torch.zeros(shape)

    monkeypatch.setattr(P, "sample", fake_sample)
    W = 50
    kv = prior.mean.expand(1, W, -1).clone() + 0.1  # plausible features
    km = torch.zeros(1, W, kv.shape[-1])
    km[:, :20] = 1.0
    km[:, 20:30] = torch.linspace(1, 0, 12)[1:-1][None, :, None]
    prior._sample_window(
        prior.embed(["a person walks forward"]), W, 2.5, 5, 0.0, P.RootControl.line(W, 1.0), (kv, km), None
    )
    ip = seen["inpaint"]
    target = prior.normalise(kv)
    assert torch.allclose(
        ip.value[:, :30, 4:], target[:, :30, 4:], atol=1e-5
    )  # every non-root channel, soft frames too
    assert torch.allclose(ip.mask[:, 20:30, 4:], km[:, 20:30, 4:])


def test_a_high_noise_share_draws_that_share_of_timesteps_from_the_top_of_the_schedule(tiny_prior, monkeypatch):
    import mi_msdi.prior.prior as pp

    prior, _, corpus, enc = tiny_prior
    seen = []
    real = pp.timestep_weight
    monkeypatch.setattr(pp, "timestep_weight", lambda sch, t, g: (seen.append(t.clone()), real(sch, t, g))[1])
    cfg = MDMConfig(nfeats=FDIM, latent_dim=32, ff_size=64, num_layers=1, num_heads=2, text_dim=8)
    for share in (0.0, 1.0):
        seen.clear()
        train_prior(
            corpus,
            os.path.join(os.path.dirname(corpus), f"high{share}.pt"),
            cfg,
            TrainConfig(steps=8, batch=16, min_len=8, high_noise_share=share),
            text_encoder=enc,
            progress=False,
            log=lambda *a: None,
        )
        t = torch.cat(seen)
        high = (t >= int(pp.HIGH_NOISE_FROM * 1000)).float().mean()
        assert (high == 1.0) if share == 1.0 else (0.2 < high < 0.6)  # uniform: 40 % of [0, 1000) is that high
    with pytest.raises(PriorError, match="high_noise_share"):
        TrainConfig(high_noise_share=1.5)


def test_a_start_state_is_given_to_the_network_in_training(tiny_prior, monkeypatch):
    """TrainConfig.p_known_start: some samples get their whole root known over their first frames
    (for a network that is to go on from a start state)."""
    import mi_msdi.prior.prior as pp

    prior, _, corpus, enc = tiny_prior
    seen = []
    real = pp.impose_known
    monkeypatch.setattr(pp, "impose_known", lambda x, v, k: (seen.append(k.clone()), real(x, v, k))[1])
    cfg = MDMConfig(nfeats=FDIM, latent_dim=32, ff_size=64, num_layers=1, num_heads=2, text_dim=8)
    quiet = lambda *a: None  # noqa: E731
    train_prior(
        corpus,
        os.path.join(os.path.dirname(corpus), "start.pt"),
        cfg,
        TrainConfig(steps=6, batch=8, min_len=8, p_known=0.5, p_known_height=0.0, p_known_start=1.0, start_frames=3),
        text_encoder=enc,
        progress=False,
        log=quiet,
    )
    assert seen
    for k in seen:  # every sample: all four root channels over its first 1..3 frames, then the velocities or nothing
        prefix = (k == 1).all(-1).float().argmin(-1)  # the first frame not wholly known
        assert ((prefix >= 1) & (prefix <= 3)).all()
        velocities = (k[:, :, :3] == 1).all(-1).all(-1)
        assert (k[~velocities][:, 3:] == 0).all() and (k[velocities][:, 3:, 3] == 0).all()
    with pytest.raises(PriorError, match="start_frames"):
        TrainConfig(start_frames=0)
    with pytest.raises(PriorError, match="p_known_start"):
        TrainConfig(p_known_start=1.5)
