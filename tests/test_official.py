"""Official MDM checkpoints, CLIP text and HumanML3D's own features ("Bring your own motion models").

Oracles: HumanML3D's sample 012314 as the dataset ships it (``new_joint_vecs`` = the features its
``process_file`` computed, ``new_joints`` = its ``recover_from_ric`` of them) and its Mean/Std
(tests/fixtures/humanml3d, DATA.md); OpenAI CLIP's ``encode_text`` written out in float64 below and
token ids of OpenAI's ``SimpleTokenizer``. Model files are built here with random weights in the
layouts the official trainers write.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch

from mi_msdi.body import features as F
from mi_msdi.body.models import MannequinBody
from mi_msdi.body.motion import joint_positions, load_motion
from mi_msdi.body.rotations import rotation_about_y
from mi_msdi.prior.load import load_prior, text_encoder_from_spec
from mi_msdi.prior.model import MDM
from mi_msdi.prior.official import OfficialMDM, humanml3d_features, official_config
from mi_msdi.prior.prior import PriorError, RootControl
from mi_msdi.prior.protocol import Prior
from mi_msdi.prior.text import CLIPEncoder, TextEncoderError

HERE = os.path.dirname(__file__)
HML = os.path.join(HERE, "fixtures", "humanml3d")


@pytest.fixture(scope="module")
def walk_X():
    """A real corpus window (80 frames) shipped for the prior's tests."""
    from importlib.resources import files

    d = np.load(str(files("mi_msdi") / "data" / "prior_eval_windows.npz"))
    return torch.tensor(d["X"][0], dtype=torch.float32)


def hml_sample():
    J = torch.tensor(np.load(os.path.join(HML, "new_joints_012314.npy")), dtype=torch.float64)
    V = torch.tensor(np.load(os.path.join(HML, "new_joint_vecs_012314.npy")), dtype=torch.float64)
    return J, V


# ---------------------------------------------------------------------------------------------
# HumanML3D's features against the dataset's own files


def test_recover_joints_reproduces_humanml3d_new_joints():
    J, V = hml_sample()
    assert (F.recover_joints(V) - J).abs().max() < 1e-6


def test_joints_to_features_reproduce_humanml3d_process_file():
    """new_joints_012314 -> features, against the dataset's new_joint_vecs_012314, at the precision of
    HumanML3D's own process_file on those joints (3.0e-4 / 6.8e-3 / 1.3e-2 / 4.1e-4)."""
    from mi_msdi.body.humanml3d import process_file

    J, V = hml_sample()
    f = process_file(J)
    n = len(f)
    assert n == len(J) - 1
    gap = {
        name: (f[:, sl] - V[:n, sl]).abs().max().item()
        for name, sl in (
            ("root", F.ROOT),
            ("ric", F.RIC),
            ("rot", F.ROT),
            ("vel", F.LOCAL_VEL),
            ("contacts", F.CONTACTS),
        )
    }
    assert gap["root"] <= 1e-3 and gap["vel"] <= 1e-3 and gap["ric"] <= 1e-2 and gap["rot"] <= 2e-2, gap
    assert gap["contacts"] == 0.0, gap
    assert abs(f[0, 0] - V[0, 0]) < 1e-4 and abs(V[0, 0]) > 0.1  # frame 0's root turn: the identity quirk
    assert torch.equal(humanml3d_features(J)[:n], f) and torch.equal(humanml3d_features(J)[-1], f[-1])


def test_each_humanml3d_quirk_is_needed():
    """With the across vector process_file's comment intends, or with frame 0's own heading instead
    of the identity, the RIC channels part from the dataset's by more than the 1e-2 target."""
    from mi_msdi.body import humanml3d as H

    J, V = hml_sample()
    P = H.canonical_joints(J)
    n = len(P) - 1

    def ric_gap(theta, rows=slice(None)):
        R_inv = rotation_about_y(-theta)
        ric = F.heading_frame_positions(P[:, 1:], P[:, 0], R_inv)[:-1].reshape(n, -1)
        return (ric[rows] - V[:n, F.RIC][rows]).abs().max().item()

    unflipped = F.heading_angle(P)
    unflipped = torch.cat([torch.zeros(1, dtype=P.dtype), unflipped[1:]])
    assert ric_gap(H.ik_heading(P)) < 1e-2
    assert ric_gap(unflipped) > 1e-2
    assert ric_gap(H.ik_heading(P, first_identity=False), rows=slice(0, 1)) > 1e-2


def test_bone_lengths_constant_is_the_dataset_skeleton():
    J, _ = hml_sample()
    assert torch.allclose(F.bone_lengths(J), torch.tensor(F.HML_BONE_LENGTHS, dtype=J.dtype), atol=2e-6)


def test_humanml3d_features_of_our_body_use_humanml3d_skeleton(walk_X):
    body = MannequinBody()
    J = joint_positions(walk_X, body)[:, :22].double()
    f = humanml3d_features(J)
    R = F.recover_joints(f)
    assert torch.allclose(F.bone_lengths(R), torch.tensor(F.HML_BONE_LENGTHS, dtype=R.dtype), atol=1e-6)
    assert abs(R[..., 1].min()) < 1e-9  # on the floor
    # the rotation channels describe the same bones: FK of them on HumanML3D's skeleton = the joints
    six = f[:, F.ROT].reshape(-1, 21, 6)
    a, b = six[..., :3], six[..., 3:]  # HumanML3D's 6D: the first two columns
    M = torch.stack([a, b, torch.cross(a, b, dim=-1)], -1)
    raw = torch.tensor(F.RAW_OFFSETS, dtype=R.dtype)
    from mi_msdi.body.humanml3d import canonical_joints, ik_heading

    U = canonical_joints(J)  # J's bone directions, facing +Z at frame 0
    theta = ik_heading(U)[:-1]
    J, M = U[:-1], M[:-1]  # the last row repeats the one before
    for chain in F.KINEMATIC_CHAIN:
        G = rotation_about_y(-theta)
        for a, b in zip(chain[:-1], chain[1:]):
            G = G @ M[:, b - 1]
            bone = G @ raw[b]  # the rest direction turned by the bone's global rotation
            want = J[:, b] - J[:, a]
            want = want / want.norm(dim=-1, keepdim=True)
            assert (bone - want).abs().max() < 1e-6


def test_humanml3d_features_gradient_matches_finite_differences(walk_X):
    body = MannequinBody()
    J = joint_positions(walk_X[:12], body)[:, :22].double().detach().requires_grad_(True)
    w = torch.randn(12, F.DIM, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    (humanml3d_features(J) * w).sum().backward()
    g = J.grad
    for n, j, c in [(3, 7, 0), (5, 1, 2), (8, 16, 1), (0, 0, 1)]:
        e = torch.zeros_like(J)
        e[n, j, c] = 1e-6
        with torch.no_grad():
            fd = ((humanml3d_features(J + e) - humanml3d_features(J - e)) * w).sum() / 2e-6
        assert abs(fd - g[n, j, c]) <= 1e-5 * max(1.0, abs(fd)), (n, j, c, fd, g[n, j, c])


# ---------------------------------------------------------------------------------------------
# CLIP text tower


def random_clip_state(width=64, layers=2, embed=512, vocab=49408, ctx=77, seed=0) -> dict:
    """OpenAI CLIP's state-dict layout (text tower plus a token image weight), random weights."""
    g = torch.Generator().manual_seed(seed)

    def r(*s, k=0.02):
        return torch.randn(*s, generator=g) * k

    st = {
        "token_embedding.weight": r(vocab, width),
        "positional_embedding": r(ctx, width, k=0.01),
        "ln_final.weight": 1 + r(width, k=0.1),
        "ln_final.bias": r(width),
        "text_projection": r(width, embed, k=width**-0.5),
        "logit_scale": torch.tensor(4.6),
        "visual.conv1.weight": r(8, 3, 4, 4),
    }
    for i in range(layers):
        p = f"transformer.resblocks.{i}."
        st.update(
            {
                p + "ln_1.weight": 1 + r(width, k=0.1),
                p + "ln_1.bias": r(width),
                p + "ln_2.weight": 1 + r(width, k=0.1),
                p + "ln_2.bias": r(width),
                p + "attn.in_proj_weight": r(3 * width, width, k=width**-0.5),
                p + "attn.in_proj_bias": r(3 * width),
                p + "attn.out_proj.weight": r(width, width, k=width**-0.5),
                p + "attn.out_proj.bias": r(width),
                p + "mlp.c_fc.weight": r(4 * width, width, k=width**-0.5),
                p + "mlp.c_fc.bias": r(4 * width),
                p + "mlp.c_proj.weight": r(width, 4 * width, k=(4 * width) ** -0.5),
                p + "mlp.c_proj.bias": r(width),
            }
        )
    return st


def reference_encode_text(st: dict, ids: torch.Tensor) -> torch.Tensor:
    """OpenAI CLIP's ``encode_text`` (causal pre-LN transformer, QuickGELU, the end token's state
    projected), float64."""
    d = {k: v.double() for k, v in st.items()}
    x = d["token_embedding.weight"][ids] + d["positional_embedding"]
    W, n = x.shape[-1], ids.shape[1]
    H = W // 64
    mask = torch.full((n, n), float("-inf"), dtype=torch.float64).triu(1)

    def ln(x, p):
        return torch.nn.functional.layer_norm(x, (W,), d[p + ".weight"], d[p + ".bias"], 1e-5)

    def heads(t):
        return t.reshape(*t.shape[:2], H, 64).transpose(1, 2)

    layers = len({k.split(".")[2] for k in st if k.startswith("transformer.resblocks.")})
    for i in range(layers):
        p = f"transformer.resblocks.{i}."
        q, k, v = (ln(x, p + "ln_1") @ d[p + "attn.in_proj_weight"].T + d[p + "attn.in_proj_bias"]).chunk(3, -1)
        a = torch.softmax(heads(q) @ heads(k).transpose(-1, -2) / 8.0 + mask, -1) @ heads(v)
        x = x + a.transpose(1, 2).reshape(x.shape) @ d[p + "attn.out_proj.weight"].T + d[p + "attn.out_proj.bias"]
        h = ln(x, p + "ln_2") @ d[p + "mlp.c_fc.weight"].T + d[p + "mlp.c_fc.bias"]
        x = x + (h * torch.sigmoid(1.702 * h)) @ d[p + "mlp.c_proj.weight"].T + d[p + "mlp.c_proj.bias"]
    x = ln(x, "ln_final")
    return x[torch.arange(len(ids)), ids.argmax(-1)] @ d["text_projection"]


@pytest.fixture(scope="module")
def clip_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("clip") / "ViT-B-32.pt"
    torch.save(random_clip_state(), p)
    return str(p)


@pytest.fixture(scope="module")
def clip_encoder(clip_file):
    return CLIPEncoder(clip_file)


def test_clip_tokens_are_openai_clip_tokens(clip_encoder):
    ids = clip_encoder.tokenize(["a person walks forward", "The human JUMPS onto the table!", "café “quotes”"])
    # ids from OpenAI's SimpleTokenizer (clip.tokenize) for the same strings
    assert ids[0, :6].tolist() == [49406, 320, 2533, 8192, 2342, 49407] and ids[0, 6:].eq(0).all()
    assert ids[1, :9].tolist() == [49406, 518, 2751, 18911, 3141, 518, 2175, 256, 49407]
    assert ids[2, :6].tolist() == [49406, 15304, 257, 5808, 257, 49407]  # ftfy: curly quotes -> '"'
    assert ids.shape == (3, 77)
    long = clip_encoder.tokenize([" ".join(["walk"] * 40)])[0]  # MDM keeps 20 tokens for HumanML3D
    assert long[:22].tolist() == [49406] + [2374] * 20 + [49407] and long[22:].eq(0).all()


def test_clip_embedding_equals_openai_encode_text(clip_file, clip_encoder):
    texts = ["a person walks forward", "the human jumps onto the table and then sits down slowly"]
    e = clip_encoder(texts)
    ref = reference_encode_text(torch.load(clip_file), clip_encoder.tokenize(texts))
    assert e.shape == (2, 512) and (e.double() - ref).abs().max() < 1e-5


@pytest.mark.slow
def test_full_size_vit_b32_text_tower(tmp_path):
    """The real ViT-B/32 text-tower sizes (width 512, 12 layers, 8 heads; ~63 M parameters, a
    250 MB file): loaded with the sizes read from the tensors, equal to encode_text."""
    st = random_clip_state(width=512, layers=12)
    path = tmp_path / "ViT-B-32.pt"
    torch.save(st, path)
    enc = CLIPEncoder(str(path))
    assert enc.model.config.num_attention_heads == 8 and enc.model.config.num_hidden_layers == 12
    texts = ["a person walks forward", "a person sits down on a chair"]
    assert (enc(texts).double() - reference_encode_text(st, enc.tokenize(texts))).abs().max() < 1e-4


def test_clip_embedding_equals_open_clips_own(tmp_path):
    """Where open_clip imports (it needs a torchvision that loads against this torch; the CPU
    machines here only reach CUDA torchvision wheels, so this is skipped there), our encoder on
    open_clip's own ViT-B-32 weights gives open_clip's ``encode_text``."""
    try:
        import open_clip
    except Exception as e:  # noqa: BLE001  (ImportError, or torchvision's "operator ... does not exist")
        pytest.skip(f"open_clip not importable here: {type(e).__name__}: {str(e).splitlines()[0]}")
    torch.manual_seed(0)
    model = open_clip.create_model("ViT-B-32", pretrained=None).eval()
    path = tmp_path / "open_clip_pytorch_model.bin"
    torch.save(model.state_dict(), path)
    texts = ["a person walks forward", "someone jumps onto a box"]
    with torch.no_grad():
        want = model.encode_text(open_clip.get_tokenizer("ViT-B-32")(texts))
    assert (CLIPEncoder(str(path))(texts) - want).abs().max() < 1e-4


def test_clip_loads_torchscript_archives(tmp_path, clip_file, clip_encoder):
    """OpenAI's ViT-B-32.pt is a TorchScript archive: a scripted module tree with CLIP's names."""
    st = torch.load(clip_file)
    root = torch.nn.Module()
    for key, value in st.items():
        *path, leaf = key.split(".")
        m = root
        for name in path:
            if not hasattr(m, name):
                m.add_module(name, torch.nn.Module())
            m = getattr(m, name)
        m.register_buffer(leaf, value)
    p = tmp_path / "ViT-B-32.pt"
    torch.jit.script(root).save(str(p))
    texts = ["a person runs in a circle"]
    assert torch.equal(CLIPEncoder(str(p))(texts), clip_encoder(texts))


def test_clip_errors_are_one_line(tmp_path):
    with pytest.raises(TextEncoderError, match="CLIP weights not found"):
        CLIPEncoder(str(tmp_path / "nope.pt"))
    bad = tmp_path / "bad.pt"
    torch.save({"foo": torch.zeros(1)}, bad)
    with pytest.raises(TextEncoderError, match="not a CLIP checkpoint"):
        CLIPEncoder(str(bad))
    with pytest.raises(TextEncoderError, match="expected 'minilm' or 'clip:PATH'"):
        text_encoder_from_spec("bert:x")


# ---------------------------------------------------------------------------------------------
# official MDM files

ARGS = {
    "dataset": "humanml",
    "arch": "trans_enc",
    "latent_dim": 64,
    "layers": 2,
    "cond_mask_prob": 0.1,
    "noise_schedule": "cosine",
    "diffusion_steps": 1000,
    "text_encoder_type": "clip",
    "emb_trans_dec": False,
    "pos_embed_max_len": 5000,
    "mask_frames": True,
    "sigma_small": True,
    "unconstrained": False,
}


def write_official(folder, args=ARGS, ema=True, seed=0) -> str:
    """An official-layout MDM checkpoint folder: model000000100.pt and args.json."""
    os.makedirs(folder, exist_ok=True)
    torch.manual_seed(seed)
    sd = MDM(official_config(args, 512)).state_dict()
    ck = {"model": sd, "model_avg": {k: v.clone() for k, v in sd.items()}} if ema else sd
    path = os.path.join(folder, "model000000100.pt")
    torch.save(ck, path)
    with open(os.path.join(folder, "args.json"), "w") as f:
        json.dump(args, f)
    return path


@pytest.fixture(scope="module")
def official(tmp_path_factory):
    return write_official(str(tmp_path_factory.mktemp("mdm")))


def test_official_checkpoint_loads_and_samples_in_windows(official, clip_encoder):
    prior = load_prior(official, clip_encoder, HML)
    assert isinstance(prior, OfficialMDM) and isinstance(prior, Prior)
    assert prior.max_len == 196 and prior.schedule.T == 1000
    assert torch.allclose(prior.mean, torch.tensor(np.load(os.path.join(HML, "Mean.npy"))))
    ck = torch.load(official)
    assert torch.equal(prior.model.mdm.embed_text.weight, ck["model_avg"]["embed_text.weight"])
    X = prior.sample(
        "a person walks", frames=230, steps=3, fit_iters=0, control=RootControl.line(230, 1.0, height=0.93)
    )
    assert X.shape == (1, 230, 135) and torch.isfinite(X).all()
    # the root follows the imposed line on our body's scale (the control is scaled to HumanML3D's)
    pel = joint_positions(X[0], MannequinBody())[:, 0]
    speed = (pel[-60, 2] - pel[60, 2]) / (110 / 20)
    assert abs(speed - 1.0) < 0.05
    # feet held while sampling stand on HumanML3D's floor (its lowest joint, a toe, at 0)
    body = MannequinBody()
    rest = prior.foot_rest_heights(body)
    ours = body.rest_joints()[list(F.FOOT_JOINTS), 1]
    assert rest.min() == 0 and torch.allclose(rest, (ours - ours.min()).float() * prior.skeleton_scale(body))
    X = prior.sample(
        "a person walks",
        frames=40,
        steps=3,
        fit_iters=0,
        hold_feet=0.04,
        control=RootControl.line(40, 1.0, height=0.93),
    )
    assert torch.isfinite(X).all()


def test_official_features_feed_msds_gradients(official, clip_encoder, walk_X):
    from mi_msdi.prior.guidance import MSDS

    prior = load_prior(official, clip_encoder, HML)
    X = walk_X[:40].clone().requires_grad_(True)
    MSDS(prior, body=MannequinBody())(X, "a person walks")["loss"].backward()
    assert torch.isfinite(X.grad).all() and X.grad.abs().sum() > 0


def test_official_file_errors_name_the_file(tmp_path, official, clip_encoder):
    with pytest.raises(PriorError, match="--text-encoder clip:PATH"):
        load_prior(official, None, HML)
    with pytest.raises(PriorError, match="--humanml3d-stats DIR"):
        load_prior(official, clip_encoder, None)
    with pytest.raises(PriorError, match="Mean.npy: missing"):
        load_prior(official, clip_encoder, str(tmp_path))
    np.save(tmp_path / "Mean.npy", np.zeros(251, np.float32))
    np.save(tmp_path / "Std.npy", np.ones(251, np.float32))
    with pytest.raises(PriorError, match=r"shape \(251,\)"):
        load_prior(official, clip_encoder, str(tmp_path))
    for key, value, msg in [
        ("dataset", "kit", "only HumanML3D"),
        ("arch", "trans_dec", "transformer-encoder"),
        ("text_encoder_type", "bert", "CLIP-conditioned"),
        ("context_len", 20, "prefix"),
    ]:
        p = write_official(str(tmp_path / key), {**ARGS, key: value})
        with pytest.raises(PriorError, match=msg):
            load_prior(p, clip_encoder, HML)
    p = write_official(str(tmp_path / "wrong"), ARGS)
    with open(os.path.join(os.path.dirname(p), "args.json"), "w") as f:
        json.dump({**ARGS, "latent_dim": 128}, f)
    with pytest.raises(PriorError, match="does not match its args.json"):
        load_prior(p, clip_encoder, HML)
    os.remove(os.path.join(os.path.dirname(p), "args.json"))
    with pytest.raises(PriorError, match="args.json its trainer wrote"):
        load_prior(p, clip_encoder, HML)
    with pytest.raises(PriorError, match="--humanml3d-stats is for official MDM"):
        load_prior(None, None, HML)


def test_cli_sample_on_official_files(tmp_path, official, clip_file):
    from mi_msdi.cli import main

    out = tmp_path / "s.npz"
    rc = main(
        [
            "sample",
            "a person walks",
            "--prior",
            official,
            "--text-encoder",
            f"clip:{clip_file}",
            "--humanml3d-stats",
            HML,
            "--frames",
            "40",
            "--steps",
            "3",
            "--out",
            str(out),
        ]
    )
    assert rc == 0 and load_motion(str(out)).X.shape == (40, 135)
    rc = main(["sample", "a person walks", "--prior", official, "--humanml3d-stats", HML, "--out", str(out)])
    assert rc == 2  # one-line error: official MDM needs CLIP


@pytest.mark.e2e
def test_cli_generate_on_official_files(tmp_path, official, clip_file):
    """The whole job on an official-layout MDM: plan, windowed sampling with the plan scaled to
    HumanML3D's skeleton, MSDS through its features, renders, metrics."""
    from mi_msdi.cli import main

    out = tmp_path / "run"
    from mi_msdi.metrics.vposer import load_vposer

    vposer = tmp_path / "V02_05.ckpt"  # the shipped judge's weights in the official layout
    torch.save({"state_dict": {f"vp_model.{k}": v for k, v in load_vposer().state_dict().items()}}, vposer)
    rc = main(
        [
            "generate",
            "walk two meters forward",
            "--prior",
            official,
            "--text-encoder",
            f"clip:{clip_file}",
            "--humanml3d-stats",
            HML,
            "--vposer",
            str(vposer),
            "--iterations",
            "3",
            "--res",
            "16",
            "--count",
            "400",
            "--render-every",
            "40",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    assert rc == 0
    m = json.load(open(out / "metrics.json"))
    assert np.isfinite(m["plausibility"]) and np.isfinite(m["prior_denoising_error"])
    X = load_motion(str(out / "motion.npz")).X
    from mi_msdi.metrics.vposer import pose_kl

    assert abs(m["plausibility"] - float(pose_kl(torch.as_tensor(X), load_vposer()).mean())) < 1e-3
    assert load_motion(str(out / "motion.npz")).X.shape[0] == m["frames"]


@pytest.mark.e2e
def test_eval_suite_runs_on_official_files(tmp_path, official, clip_file):
    """`mi-msdi eval --suite` hands the official prior to every run (one prompt, one variant)."""
    from mi_msdi.pipeline.suite import run_suite
    from mi_msdi.pipeline.generate import GenerateOptions
    from mi_msdi.optimise.msdi import MSDIConfig

    base = GenerateOptions(
        "",
        res=16,
        spp=1,
        count=400,
        render_every=40,
        msdi=MSDIConfig(iterations=2),
        prior=official,
        text_encoder=f"clip:{clip_file}",
        humanml3d_stats=HML,
    )
    rows = run_suite(
        str(tmp_path / "suite"),
        base,
        prompts=[("walk two meters forward", "box")],
        variants={"MSDI": {}},
        log=lambda *_: None,
    )
    assert len(rows) == 1 and np.isfinite(rows[0]["plausibility"])
    run = json.load(open(tmp_path / "suite" / "00-MSDI" / "run.json"))
    assert "model000000100.pt" in json.dumps(run)  # the official checkpoint was used


# ---------------------------------------------------------------------------------------------
# HumanML3D files in and out


def test_export_writes_files_humanml3d_reads_back_and_they_load_as_motion(tmp_path, walk_X):
    """``mi-msdi export``: new_joint_vecs whose recover_from_ric (ours equals HumanML3D's to 1e-6,
    above) is the motion's joints on HumanML3D's skeleton; a new_joint_vecs file loads as a motion."""
    from mi_msdi.body import humanml3d as H
    from mi_msdi.body.motion import Motion, save_motion
    from mi_msdi.cli import main

    body = MannequinBody()
    save_motion(Motion(walk_X), str(tmp_path / "walk.npz"))
    assert main(["export", str(tmp_path / "walk.npz"), "--humanml3d", str(tmp_path / "hml"), "--name", "000001"]) == 0
    vecs = np.load(tmp_path / "hml" / "new_joint_vecs" / "000001.npy")
    joints = np.load(tmp_path / "hml" / "new_joints" / "000001.npy")
    assert vecs.shape == (len(walk_X) - 1, 263) and joints.shape == (len(walk_X) - 1, 22, 3)
    assert vecs.dtype == np.float32 and joints.dtype == np.float32
    # HumanML3D's recover_from_ric of the exported features = the motion's canonical joints
    J = joint_positions(walk_X.double(), body)[:, :22]
    want = H.canonical_joints(J)[:-1]
    assert (F.recover_joints(torch.from_numpy(vecs).double()) - want).abs().max() < 1e-4
    assert (torch.from_numpy(joints).double() - want).abs().max() < 1e-4
    # and back: the clip as a motion on our body walks the same root path, its bones point the same way
    m = load_motion(str(tmp_path / "hml" / "new_joint_vecs" / "000001.npy"), body=body)
    assert m.fps == 20 and len(m) == len(vecs)
    Jb = joint_positions(m.X.double(), body)[:, :22]
    back = F.uniform_skeleton(Jb, torch.tensor(F.HML_BONE_LENGTHS, dtype=Jb.dtype))
    assert (back[:, 0] - torch.from_numpy(joints).double()[:, 0]).abs().max() < 1e-4  # the root path
    assert (back - torch.from_numpy(joints).double()).norm(dim=-1).mean() < 0.03  # spine3's three bones: a fit


def test_humanml3d_file_errors_are_one_line(tmp_path):
    from mi_msdi.body.motion import MotionError

    np.save(tmp_path / "bad.npy", np.zeros((5, 10), np.float32))
    with pytest.raises(MotionError, match=r"bad.npy: shape \(5, 10\)"):
        load_motion(str(tmp_path / "bad.npy"), body=MannequinBody())
    np.save(tmp_path / "ok.npy", np.zeros((5, 263), np.float32))
    with pytest.raises(MotionError, match="load it with the body"):
        load_motion(str(tmp_path / "ok.npy"))
