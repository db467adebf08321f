"""Hostile files: model files that try to run code, configuration bombs, damaged checkpoints,
PLY headers that lie, and user files beside or inside output folders.

Every malicious pickle here would create ``PWNED`` if it were unpickled by ``pickle.load`` or
``torch.load(weights_only=False)``; each test asserts the file is refused (or read as data) and
the marker never appears, so each fails if the protection is removed."""

import argparse
import os
import pickle
import sys
import types

import numpy as np
import pytest
import torch

from mi_msdi.safeload import UnsafeFileError, load_npz, load_pickle, load_torch, to_array


class _Payload:
    """Unpickling this runs ``touch PATH``."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (os.system, (f"touch {self.path}",))


@pytest.fixture
def marker(tmp_path):
    path = tmp_path / "PWNED"
    yield path
    assert not path.exists(), "code from a model file ran"


def _evil_torch(path, marker, **payload):
    torch.save({**payload, "x": _Payload(marker)}, path)
    return str(path)


def test_the_payload_really_runs_code_when_unpickled_unsafely(tmp_path):
    p = tmp_path / "probe.pt"
    flag = tmp_path / "probe-ran"
    torch.save({"x": _Payload(flag)}, p)
    torch.load(p, weights_only=False)
    assert flag.exists()


# -- the loaders --------------------------------------------------------------------------------------


def test_load_torch_refuses_a_pickled_callable_and_names_it(tmp_path, marker):
    p = _evil_torch(tmp_path / "a.pt", marker, state_dict={"w": torch.ones(2)})
    with pytest.raises(UnsafeFileError, match=r"a\.pt: refused .* asks to call posix\.system"):
        load_torch(p)


def test_load_torch_reads_lightning_bookkeeping_as_inert_records(tmp_path):
    p = tmp_path / "ok.ckpt"
    torch.save(
        {
            "state_dict": {"w": torch.ones(2)},
            "hyper_parameters": argparse.Namespace(lr=0.1),
            "np": np.arange(3.0),
            "od": __import__("collections").OrderedDict(a=1),
        },
        p,
    )
    ck = load_torch(str(p))
    assert torch.equal(ck["state_dict"]["w"], torch.ones(2)) and np.array_equal(ck["np"], np.arange(3.0))
    assert "argparse.Namespace" in repr(ck["hyper_parameters"]) and ck["hyper_parameters"].state == {"lr": 0.1}


def test_load_pickle_reads_an_smplx_style_pickle_with_sparse_and_chumpy_arrays(tmp_path):
    import scipy.sparse as sp

    # a stand-in 'chumpy.ch.Ch' (chumpy is not installed): pickled as its class + state, as real files are
    mod = types.ModuleType("chumpy.ch")

    class Ch:
        def __init__(self, x):
            self.x = x

    Ch.__module__, Ch.__qualname__ = "chumpy.ch", "Ch"
    mod.Ch = Ch
    sys.modules["chumpy"], sys.modules["chumpy.ch"] = types.ModuleType("chumpy"), mod
    try:
        dense = np.arange(12.0).reshape(3, 4)
        data = {
            "v_template": np.ones((5, 3)),
            "J_regressor": sp.csc_matrix(dense),
            "Jr": sp.csr_matrix(dense),
            "shapedirs": Ch(np.full((5, 3, 2), 0.5)),
            "bs_style": "lbs",
        }
        with open(tmp_path / "m.pkl", "wb") as f:
            pickle.dump(data, f, protocol=2)
    finally:
        del sys.modules["chumpy"], sys.modules["chumpy.ch"]
    got = load_pickle(str(tmp_path / "m.pkl"))
    assert np.array_equal(to_array(got["J_regressor"]), dense) and np.array_equal(to_array(got["Jr"]), dense)
    assert np.array_equal(to_array(got["shapedirs"]), np.full((5, 3, 2), 0.5)) and got["bs_style"] == "lbs"


def test_load_pickle_and_npz_refuse_code(tmp_path, marker):
    with open(tmp_path / "m.pkl", "wb") as f:
        pickle.dump({"v_template": np.ones(3), "f": _Payload(marker)}, f)
    with pytest.raises(UnsafeFileError, match="m.pkl: refused"):
        load_pickle(str(tmp_path / "m.pkl"))
    np.savez(tmp_path / "m.npz", v_template=np.ones(3), f=np.array([_Payload(marker)], dtype=object))
    with pytest.raises(UnsafeFileError, match="m.npz: refused"):
        load_npz(str(tmp_path / "m.npz"))
    np.savez(tmp_path / "ok.npz", a=np.ones(3), joint2num=np.array({"pelvis": 0}, dtype=object))
    ok = load_npz(str(tmp_path / "ok.npz"))
    assert ok["joint2num"].item() == {"pelvis": 0}


# -- every entry point that reads a model file --------------------------------------------------------


def test_prior_checkpoints_that_run_code_are_refused(tmp_path, marker):
    from mi_msdi.prior.prior import MotionPrior, PriorError

    for name, extra in (("plain.pt", {}), ("format.pt", {"format": "mi_msdi-prior-2"})):
        p = _evil_torch(tmp_path / name, marker, **extra)
        with pytest.raises(PriorError, match=f"{name}: refused"):
            MotionPrior.load(p)


def test_damaged_prior_checkpoints_are_one_line_errors(tmp_path):
    from mi_msdi.prior.prior import MotionPrior, PriorError, default_checkpoint

    good = torch.load(default_checkpoint(), weights_only=True)
    for name, change, expect in (
        ("nan-std", {"std": torch.full((263,), float("nan"))}, "'std' holds non-finite"),
        ("short-mean", {"mean": torch.zeros(10)}, r"'mean' must be a tensor of 263 values.*\(10,\)"),
        ("no-config", {"config": None}, "needs a 'config' dict"),
        (
            "bad-shape",
            {"state_dict": {**good["state_dict"], "embed_text.weight": torch.zeros(3, 3)}},
            "does not match its config.*embed_text",
        ),
    ):
        ck = {**good, **change}
        torch.save(ck, tmp_path / f"{name}.pt")
        with pytest.raises(PriorError, match=expect):
            MotionPrior.load(str(tmp_path / f"{name}.pt"))


def test_msdi_resume_checkpoint_that_runs_code_is_refused(tmp_path, marker):
    from mi_msdi.optimise.msdi import MSDIConfig, MSDIOptimizer

    p = _evil_torch(tmp_path / "checkpoint.pt", marker, iteration=1)
    opt = MSDIOptimizer.__new__(MSDIOptimizer)
    opt.cfg, opt.contact = MSDIConfig(iterations=2), None
    with pytest.raises(UnsafeFileError, match="checkpoint.pt: refused"):
        opt.run(torch.zeros(4, 135), checkpoint=p, resume=True, progress=False)


def test_vposer_files_that_run_code_are_refused_in_every_form(tmp_path, marker):
    from mi_msdi.metrics.vposer import VPoser, VPoserError, load_vposer

    sd = {f"vp_model.{k}": v for k, v in VPoser().state_dict().items()}
    snap = tmp_path / "V02_05" / "snapshots"
    snap.mkdir(parents=True)
    cases = {
        "flat.ckpt": {**sd, "x": _Payload(marker)},
        "nested.ckpt": {"state_dict": {**sd}, "callbacks": {"cb": _Payload(marker)}},
    }
    for name, payload in cases.items():
        torch.save(payload, tmp_path / name)
        with pytest.raises(VPoserError, match=f"{name}: refused"):
            load_vposer(str(tmp_path / name))
    torch.save({"state_dict": sd, "hparams": _Payload(marker)}, snap / "V02_05_epoch=1.ckpt")
    with pytest.raises(VPoserError, match="refused"):
        load_vposer(str(tmp_path / "V02_05"))


def test_smplx_files_that_run_code_are_refused(tmp_path, marker):
    from mi_msdi.body.models import ModelFileError, load_body

    with open(tmp_path / "SMPLX_NEUTRAL.pkl", "wb") as f:
        pickle.dump({"v_template": np.zeros((3, 3)), "f": _Payload(marker)}, f)
    with pytest.raises(ModelFileError, match="SMPLX_NEUTRAL.pkl: refused"):
        load_body(str(tmp_path / "SMPLX_NEUTRAL.pkl"))
    np.savez(tmp_path / "SMPLX_MALE.npz", v_template=np.zeros((3, 3)), f=np.array([_Payload(marker)], dtype=object))
    with pytest.raises(ModelFileError, match="SMPLX_MALE.npz: refused"):
        load_body(str(tmp_path / "SMPLX_MALE.npz"))


def test_clip_checkpoint_that_runs_code_is_refused(tmp_path, marker):
    from mi_msdi.prior.load import text_encoder_from_spec
    from mi_msdi.prior.text import TextEncoderError

    p = _evil_torch(tmp_path / "ViT-B-32.pt", marker, state_dict={})
    with pytest.raises(TextEncoderError, match="refused"):
        text_encoder_from_spec(f"clip:{p}")


def test_train_prior_resume_file_that_runs_code_is_refused(tmp_path, marker):
    from mi_msdi.body import features as hml
    from mi_msdi.prior.model import MDMConfig
    from mi_msdi.prior.prior import TrainConfig, train_prior
    from mi_msdi.prior.text import TableEncoder

    n, T = 4, 20
    np.savez(
        tmp_path / "corpus.npz",
        F=np.random.default_rng(0).normal(size=(n, T, hml.DIM)).astype(np.float32),
        X=np.zeros((n, T, 135), np.float32),
        lengths=np.full(n, T, np.int32),
        texts=np.array(["a person walks"] * n),
        names=np.array([str(i) for i in range(n)]),
        holdout=np.zeros(n, bool),
        fps=np.float32(20),
        max_len=np.int32(T),
        layout=np.str_("hml263"),
    )
    out = tmp_path / "p.pt"
    _evil_torch(str(out) + ".resume", marker, step=1)
    enc = TableEncoder({"a person walks": torch.ones(8)})
    with pytest.raises(UnsafeFileError, match="resume: refused"):
        train_prior(
            str(tmp_path / "corpus.npz"),
            str(out),
            MDMConfig(nfeats=hml.DIM, latent_dim=16, ff_size=16, num_layers=1, num_heads=1, text_dim=8),
            TrainConfig(steps=2, batch=2, min_len=8),
            text_encoder=enc,
            progress=False,
            log=lambda *a: None,
        )


# -- configuration files ------------------------------------------------------------------------------------


def _yaml(tmp_path, name, text) -> str:
    p = tmp_path / name
    p.write_bytes(text if isinstance(text, bytes) else text.encode())
    return str(p)


def test_yaml_bombs_and_junk_are_one_line_errors(tmp_path):
    from mi_msdi.config import ConfigError, load_yaml
    from mi_msdi.pipeline.generate import GenerateOptions

    laughs = 'a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n'
    for i in "bcdefghi":
        prev = chr(ord(i) - 1)
        laughs += f"{i}: &{i} [" + ",".join([f"*{prev}"] * 9) + "]\n"
    laughs += "instruction: *i\n"
    for name, text, expect in (
        ("bomb.yaml", laughs, "aliases"),
        ("deep.yaml", "instruction: " + "[" * 20000 + "]" * 20000 + "\n", "nested"),
        ("binary.yaml", b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe", "binary.yaml: not a text file"),
        ("big.yaml", "instruction: walk\n" + "# padding\n" * 200_000, "larger than"),
        ("iterations.yaml", "instruction: walk\nmsdi: {iterations: 1000000000000}\n", "iterations"),
        ("res.yaml", "instruction: walk\nres: 1000000\n", "res = 1000000"),
        ("window.yaml", "instruction: walk\nmsdi: {msds_window: 0}\n", "msds_window = 0"),
        ("seed.yaml", f"instruction: walk\nseed: {2**70}\n", "seed"),
        ("long.yaml", "instruction: " + "walk " * 2002 + "\n", "at most 1000"),
    ):
        with pytest.raises(ConfigError, match=expect) as e:
            load_yaml(GenerateOptions, _yaml(tmp_path, name, text))
        assert "\n" not in str(e.value) and len(str(e.value)) < 400, str(e.value)


def test_ranges_are_checked_on_the_command_line_path_too():
    from mi_msdi.config import ConfigError, with_changes
    from mi_msdi.pipeline.generate import GenerateOptions

    o = GenerateOptions("walk")
    for change, expect in (
        ({"msdi.iterations": 10**12}, "iterations"),
        ({"seed": 2**70}, "seed"),
        ({"msdi.msds_window": 0}, "msds_window"),
        ({"res": 10**6}, "res"),
        ({"instruction": "w" * 10008}, "10008 characters"),
    ):
        with pytest.raises(ConfigError, match=expect):
            with_changes(o, change).validate()
    with_changes(o, {"seed": 2**32 - 1, "msdi.iterations": 100_000}).validate()  # the bounds themselves pass


# -- PLY headers that lie ------------------------------------------------------------------------------------


def test_ply_headers_that_lie_are_refused_before_allocating(tmp_path):
    from mi_msdi.assets.gaussians import read_ply
    from mi_msdi.assets.ply import PLYError

    names = ["x", "y", "z", "opacity"]
    head = (
        b"ply\nformat binary_little_endian 1.0\nelement vertex 4000000000\n"
        + b"".join(b"property float %s\n" % n.encode() for n in names)
        + b"end_header\n"
    )
    (tmp_path / "huge.ply").write_bytes(head + b"\x00" * 64)
    with pytest.raises(PLYError, match="huge.ply: the body holds 64 bytes"):
        read_ply(str(tmp_path / "huge.ply"))
    (tmp_path / "latin.ply").write_bytes(
        b"ply\nformat ascii 1.0\ncomment caf\xe9\nelement vertex 1\nproperty float x\nend_header\n0\n"
    )
    with pytest.raises(PLYError, match="latin.ply: the PLY header holds non-ASCII"):
        read_ply(str(tmp_path / "latin.ply"))
    (tmp_path / "body.ply").write_bytes(
        b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nend_header\n0\n\xff\xfe\n"
    )
    with pytest.raises(PLYError, match="body.ply: the ASCII PLY body holds bytes that are not text"):
        read_ply(str(tmp_path / "body.ply"))


# -- output folders: nothing of the user's is touched -----------------------------------------------------


def _commit(out, files=("motion.npz",), dirs=("frames/view0",), overwrite=False):
    from mi_msdi.io import RunFolder, atomic_write_bytes
    from mi_msdi.pipeline.generate import GenerateOptions

    with RunFolder(str(out), GenerateOptions("walk").config(), overwrite=overwrite) as r:
        for d in dirs:
            os.makedirs(r.path(d), exist_ok=True)
            atomic_write_bytes(r.path(d, "0000.png"), b"png")
        for f in files:
            atomic_write_bytes(r.path(f), b"x")
        r.commit()


def test_overwrite_keeps_user_files_inside_the_runs_subfolders(tmp_path):
    from mi_msdi.io import OutputError

    out = tmp_path / "run"
    _commit(out)
    (out / "frames" / "view0" / "my_edit.png").write_bytes(b"mine")
    (out / "frames" / "notes").mkdir()
    with pytest.raises(OutputError, match="frames/notes.*frames/view0/my_edit.png.*never deletes"):
        _commit(out, overwrite=True)
    assert (out / "frames" / "view0" / "my_edit.png").read_bytes() == b"mine"
    os.remove(out / "frames" / "view0" / "my_edit.png")
    os.rmdir(out / "frames" / "notes")
    _commit(out, overwrite=True)  # only the run's own files: replaced


def test_user_folders_named_like_staging_folders_survive(tmp_path):
    out = tmp_path / "run"
    for name in ("run.partial.new-mine", "run.partial.discard-mine"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "thesis.tex").write_text("mine")
    _commit(out)
    for name in ("run.partial.new-mine", "run.partial.discard-mine"):
        assert (tmp_path / name / "thesis.tex").read_text() == "mine"


def test_out_given_as_a_link_writes_into_its_folder_and_keeps_the_link(tmp_path):
    target = tmp_path / "target"
    target.mkdir()
    link = tmp_path / "link"
    link.symlink_to(target)
    _commit(link)
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert (target / "motion.npz").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link", "target", "target.lock"]


def test_batch_never_writes_into_a_users_folder(tmp_path):
    from mi_msdi.io import BATCH_MARKER, OutputError, claim_batch_folder

    user = tmp_path / "results"
    user.mkdir()
    (user / "summary.md").write_text("my summary")
    (user / "data.csv").write_text("mine")
    with pytest.raises(OutputError, match="not an mi_msdi batch folder.*data.csv"):
        claim_batch_folder(str(user), "mi-msdi batch")
    assert (user / "summary.md").read_text() == "my summary" and not (user / BATCH_MARKER).exists()
    fresh = tmp_path / "batch"
    claim_batch_folder(str(fresh), "mi-msdi batch")
    (fresh / "summary.md").write_text("ours")
    _commit(fresh / "0001")
    claim_batch_folder(str(fresh), "mi-msdi batch")  # ours: reused
    legacy = tmp_path / "legacy"  # an earlier version's batch: summaries and run folders only
    _commit(legacy / "0001")
    (legacy / "summary.csv").write_text("id")
    claim_batch_folder(str(legacy), "mi-msdi batch")
    assert (legacy / BATCH_MARKER).is_file()


def test_eval_with_vposer_judges_the_run_or_names_the_missing_file(tmp_path, capsys):
    from mi_msdi.body.motion import Motion, save_motion
    from mi_msdi.cli import main

    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.json").write_text('{"planted": 1.0, "plausibility": 123.0}')
    save_motion(Motion.rest(5, transl=(0, 0.9, 0)), str(run / "motion.npz"))
    assert main(["eval", str(run), "--vposer", str(tmp_path / "missing.ckpt")]) == 2
    assert "missing.ckpt" in capsys.readouterr().err
    assert (
        main(["eval", str(run), "--vposer", __import__("mi_msdi.metrics.vposer", fromlist=["x"]).default_path()]) == 0
    )
    out = capsys.readouterr().out
    assert "plausibility_judge" in out and "123.0" not in out


def test_scene_xml_motion_files_keep_their_rate_and_up_axis(tmp_path):
    """A 30-fps file and a Z-up (AMASS-style) file through the gaussian_human plugin: frames count
    at 20 fps after resampling, and the Z-up body stands upright."""
    import mitsuba as mi

    import mi_msdi

    mi_msdi.init()  # Dr.Jit, Mitsuba and the plugins
    from mi_msdi.body.motion import Motion, save_motion

    X = Motion.rest(31, transl=(0, 0.9, 0)).X.clone()
    X[:, 0] = torch.linspace(0, 3, 31)  # 3 m in 30 frames at 30 fps: 1 s
    save_motion(Motion(X, fps=30.0), str(tmp_path / "m30.npz"))
    shape = mi.load_dict({"type": "gaussian_human", "motion": str(tmp_path / "m30.npz"), "frame": 10, "count": 300})
    d = np.array(mi.traverse(shape)["data"]).reshape(-1, 10)
    assert abs(d[:, 0].mean() - 1.5) < 0.05  # frame 10 at 20 fps = 0.5 s = 1.5 m (not frame 10 of 30 fps: 1.0 m)
    z = dict(np.load(tmp_path / "m30.npz"))
    z.pop("X")
    ro = np.tile(np.array([np.pi / 2, 0, 0], np.float32), (31, 1))  # AMASS: the body stands along +Z
    z.update(up_axis=np.array("z"), root_orient=ro, trans=np.tile(np.array([0, 0, 0.9], np.float32), (31, 1)))
    z["poses"][:, :3] = ro
    np.savez(tmp_path / "mz.npz", **z)
    shape = mi.load_dict({"type": "gaussian_human", "motion": str(tmp_path / "mz.npz"), "frame": 5, "count": 300})
    d = np.array(mi.traverse(shape)["data"]).reshape(-1, 10)
    assert np.ptp(d[:, 1]) > 1.4 and np.ptp(d[:, 2]) < 0.5  # tall along Y (up), thin along Z


def test_overwrite_of_a_run_from_an_earlier_version_keeps_files_added_after_it(tmp_path):
    """A marker without ``tree`` (mi_msdi before 2026-12-23) lists only the top level: below it,
    what is newer than the marker is the user's."""
    import json

    from mi_msdi.io import MARKER, OutputError

    out = tmp_path / "run"
    _commit(out)
    m = json.loads((out / MARKER).read_text())
    del m["tree"]
    (out / MARKER).write_text(json.dumps(m))
    old = os.path.getmtime(out / MARKER) - 10
    for p in [out / MARKER, *out.rglob("*")]:
        os.utime(p, (old, old))
    _commit(out, overwrite=True)  # the run's own files only: replaced
    m = json.loads((out / MARKER).read_text())
    del m["tree"]
    (out / MARKER).write_text(json.dumps(m))
    for p in [out / MARKER, *out.rglob("*")]:
        os.utime(p, (old, old))
    (out / "frames" / "view0" / "mine.png").write_bytes(b"mine")
    with pytest.raises(OutputError, match=r"holds frames/view0/mine\.png, which"):
        _commit(out, overwrite=True)
    assert (out / "frames" / "view0" / "mine.png").read_bytes() == b"mine"
