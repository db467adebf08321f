"""Bad and unusual input through every entry point, output folders that never lose a user's files,
one run per folder, and clean interrupts.

The bad-input corpus is generated here (no committed binaries): each case is a command line that
must exit with status 2 and print exactly one line on stderr, naming the file or parameter, with
no traceback."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from mi_msdi.assets.gaussians import GaussianCloud, write_ply
from mi_msdi.assets.ply import read_vertices, write_vertices
from mi_msdi.body.motion import Motion, save_motion
from mi_msdi.cli import main
from mi_msdi.io import MARKER, OutputError, RunFolder, atomic_write_bytes
from mi_msdi.pipeline.generate import GenerateOptions

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CLI = [sys.executable, "-m", "mi_msdi.cli"]
SMALL = ["--res", "16", "--spp", "1", "--count", "300", "--render-every", "1000", "--quiet"]


# ---------------------------------------------------------------------------------------------
# the corpus
# ---------------------------------------------------------------------------------------------


def _cloud(n=50, seed=0) -> GaussianCloud:
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(n, 4, generator=g)
    return GaussianCloud(
        torch.randn(n, 3, generator=g) * 0.2,
        q / q.norm(dim=1, keepdim=True),
        torch.rand(n, 3, generator=g) * 0.02 + 0.005,
        torch.rand(n, generator=g) * 0.8 + 0.1,
        torch.randn(n, 1, 3, generator=g),
    )


def _ply_variant(path, good, field, value):
    v = read_vertices(good)
    v[field][3] = value
    write_vertices(path, v)
    return path


def _motion_variant(path, **change):
    m = Motion.rest(4, transl=(0, 0.9, 0))
    save_motion(m, path)
    z = dict(np.load(path))
    z.update(change)
    with open(path, "wb") as f:
        np.savez(f, **z)
    return path


def bad_inputs(tmp) -> list[tuple[str, list[str], str]]:
    """(case, argv, text the one-line error must contain) for every class of bad input."""
    tmp = str(tmp)
    good = os.path.join(tmp, "good.ply")
    write_ply(_cloud(), good)
    blob = open(good, "rb").read()
    cases: list[tuple[str, list[str], str]] = []

    def ply(name, payload=None, field=None, value=None):
        p = os.path.join(tmp, name + ".ply")
        if payload is not None:
            with open(p, "wb") as f:
                f.write(payload)
        else:
            _ply_variant(p, good, field, value)
        return p

    head_end = blob.index(b"end_header")
    for name, p, expect in (
        ("ply-not-a-ply", ply("notply", b"hello world"), "not a PLY"),
        ("ply-truncated", ply("trunc", blob[:-100]), "truncated"),
        ("ply-header-fewer", ply("fewer", blob.replace(b"element vertex 50", b"element vertex 40")), "header declares"),
        ("ply-no-end-header", ply("nohead", blob[:head_end]), "end_header"),
        ("ply-scale-overflow", ply("bigscale", field="scale_0", value=100.0), "scale_*"),
        ("ply-opacity-overflow", ply("bigopac", field="opacity", value=1e6), "opacity"),
        ("ply-nan", ply("nan", field="x", value=np.nan), "NaN"),
        ("ply-zero-quat", None, "zero quaternion"),
    ):
        if p is None:
            v = read_vertices(good)
            for k in ("rot_0", "rot_1", "rot_2", "rot_3"):
                v[k][5] = 0
            p = os.path.join(tmp, "zeroquat.ply")
            write_vertices(p, v)
        cases.append((name, ["bind", p, "--out", os.path.join(tmp, "b.ply")], os.path.basename(p)))
        cases[-1] = cases[-1][:2] + (expect,)
        cases.append(
            (
                name + "-human",
                ["generate", "walk to the table", "--human-ply", p, "--out", os.path.join(tmp, "g")] + SMALL,
                os.path.basename(p),
            )
        )

    # motion files, through render --final (the motion is loaded first)
    for name, change, expect in (
        ("motion-zero-6d", {"X": np.zeros((4, 135), np.float32)}, "degenerate"),
        ("motion-far", {"trans": np.full((4, 3), 1e30, np.float32), "X": None}, "beyond"),
        ("motion-nan-betas", {"betas": np.full(10, np.nan, np.float32)}, "betas"),
        ("motion-rate-vector", {"mocap_frame_rate": np.array([20.0, 20.0])}, "mocap_frame_rate"),
        ("motion-rate-text", {"mocap_frame_rate": np.str_("twenty")}, "mocap_frame_rate"),
        ("motion-bad-shape", {"pose_body": np.zeros((4, 60), np.float32), "X": None}, "pose_body"),
    ):
        run = os.path.join(tmp, name)
        os.makedirs(run)
        change = {k: v for k, v in change.items()}
        if change.get("X", 0) is None:  # drop the exact X so the axis-angle arrays are read
            change.pop("X")
            p = _motion_variant(os.path.join(run, "motion.npz"), **change)
            z = dict(np.load(p))
            z.pop("X")
            with open(p, "wb") as f:
                np.savez(f, **z)
        else:
            _motion_variant(os.path.join(run, "motion.npz"), **change)
        cases.append((name, ["render", run, "--final", "--count", "100", "--res", "8", "--spp", "1"], expect))

    # a run folder whose plan.json is corrupt
    run = os.path.join(tmp, "badplan")
    os.makedirs(run)
    save_motion(Motion.rest(2, transl=(0, 0.9, 0)), os.path.join(run, "motion.npz"))
    with open(os.path.join(run, "plan.json"), "w") as f:
        f.write('{"scene": {"objects": [')
    cases.append(
        ("plan-json-corrupt", ["render", run, "--final", "--count", "100", "--res", "8", "--spp", "1"], "plan.json")
    )

    # scene XML
    xml = os.path.join(tmp, "bad.xml")
    with open(xml, "w") as f:
        f.write(
            '<scene version="3.0.0"><default name="frame" value="0"/><integrator type="path">'
            '<boolean name="aovs" value="true"/><integer name="max_depthh" value="3"/></integrator>'
            '<shape type="sphere"/></scene>'
        )
    cases += [
        ("xml-unreferenced", ["render", xml, "--out", os.path.join(tmp, "r.exr")], "max_depthh"),
        ("xml-unreferenced-all", ["render", xml, "--out", os.path.join(tmp, "r.exr")], "aovs"),
        (
            "xml-unknown-define",
            [
                "render",
                os.path.join(ROOT, "scenes", "gaussian_human.xml"),
                "-D",
                "framee=3",
                "--out",
                os.path.join(tmp, "r.exr"),
            ],
            "framee",
        ),
        ("xml-define-syntax", ["render", xml, "-D", "frame"], "NAME=VALUE"),
        (
            "xml-plugin-raises",
            [
                "render",
                os.path.join(ROOT, "scenes", "gaussian_human.xml"),
                "-D",
                "frame=100000",
                "-D",
                "count=100",
                "--out",
                os.path.join(tmp, "r.exr"),
            ],
            "'frame' = 100000",
        ),
        ("xml-missing", ["render", os.path.join(tmp, "none.xml")], "none.xml"),
    ]

    # command-line values
    cases += [
        ("cli-position-one-number", ["generate", "walk", "--object-position", "2"], "--object-position"),
        ("cli-position-nan", ["generate", "walk", "--object-position", "nan,1"], "--object-position"),
        ("cli-iterations-negative", ["generate", "walk", "--iterations", "-5"], "--iterations"),
        ("cli-lr-nan", ["generate", "walk", "--lr", "nan"], "--lr"),
        ("cli-lr-text", ["generate", "walk", "--lr", "fast"], "--lr"),
        ("cli-res-small", ["generate", "walk", "--res", "2"], "--res"),
        ("cli-frames-step-zero", ["render", tmp, "--final", "--frames", "0:10:0"], "--frames"),
        ("cli-frames-text", ["render", tmp, "--final", "--frames", "a:b"], "--frames"),
        ("cli-heading-nan", ["plan", "walk", "--heading", "nan"], "--heading"),
        ("cli-start-one-number", ["plan", "walk", "--start", "1"], "--start"),
        ("cli-object-spec", ["plan", "walk", "--object", "table@x"], "--object"),
        ("cli-shutter", ["render", tmp, "--final", "--shutter", "2"], "--shutter"),
        ("cli-empty-instruction", ["generate", " ", "--out", os.path.join(tmp, "e")], "instruction"),
    ]

    # plans
    cases += [
        ("plan-too-long", ["plan", "walk forward 5000 meters", "--out", os.path.join(tmp, "p")], "limit is"),
        ("plan-not-understood", ["plan", "levitate", "--out", os.path.join(tmp, "p")], "does not understand"),
        ("plan-bad-llm-url", ["plan", "walk", "--llm-url", "ftp://x", "--out", os.path.join(tmp, "p")], "http://"),
    ]

    # other input files
    junk = os.path.join(tmp, "junk.bin")
    with open(junk, "wb") as f:
        f.write(b"\x00garbage" * 10)
    cases += [
        (
            "smplx-missing",
            ["generate", "walk", "--smplx", os.path.join(tmp, "nope.npz"), "--out", os.path.join(tmp, "g")],
            "nope.npz",
        ),
        ("smplx-garbage", ["generate", "walk", "--smplx", junk, "--out", os.path.join(tmp, "g")], "junk.bin"),
        ("prior-garbage", ["generate", "walk", "--prior", junk, "--out", os.path.join(tmp, "g")], "junk.bin"),
        (
            "object-mesh-missing",
            ["generate", "walk to it", "--object-mesh", os.path.join(tmp, "no.obj"), "--out", os.path.join(tmp, "g")],
            "no.obj",
        ),
    ]

    # configuration files and values (ranges declared once beside the field: the same on every path)
    def config(name, text):
        p = os.path.join(tmp, name)
        with open(p, "wb") as f:
            f.write(text if isinstance(text, bytes) else text.encode())
        return p

    bomb = (
        "a: &a [x, x, x, x, x, x, x, x, x]\n"
        + "".join(f"{c}: &{c} [{', '.join(['*' + chr(ord(c) - 1)] * 9)}]\n" for c in "bcdefgh")
        + "instruction: *h\n"
    )
    g = os.path.join(tmp, "g")
    cases += [
        ("config-alias-bomb", ["generate", "--config", config("bomb.yaml", bomb), "--out", g], "aliases"),
        (
            "config-deep",
            ["generate", "--config", config("deep.yaml", "object_position: " + "[" * 20000), "--out", g],
            "deep.yaml",
        ),
        ("config-binary", ["generate", "--config", config("bin.yaml", b"\x89PNG\xff\xfe\x00"), "--out", g], "bin.yaml"),
        (
            "config-iterations",
            [
                "generate",
                "--config",
                config("it.yaml", "instruction: walk\nmsdi:\n  iterations: 1000000000000\n"),
                "--out",
                g,
            ],
            "iterations",
        ),
        (
            "config-res",
            ["generate", "--config", config("res.yaml", "instruction: walk\nres: 1000000\n"), "--out", g],
            "res",
        ),
        (
            "config-window",
            ["generate", "--config", config("w.yaml", "instruction: walk\nmsdi:\n  msds_window: 0\n"), "--out", g],
            "msds_window",
        ),
        ("cli-seed-huge", ["generate", "walk", "--seed", str(2**70), "--out", g], "seed"),
        ("cli-instruction-long", ["generate", "walk " * 2002, "--out", g], "at most 1000"),
    ]

    # damaged and hostile model files
    good_prior = torch.load(os.path.join(ROOT, "mi_msdi", "data", "prior.pt"), weights_only=True)
    for name, change, expect in (
        ("prior-nan-std", {"std": torch.full((263,), float("nan"))}, "non-finite"),
        ("prior-short-mean", {"mean": torch.zeros(10)}, "263 values"),
        ("prior-code", {"x": _Payload(os.path.join(tmp, "PWNED"))}, "refused"),
    ):
        p = os.path.join(tmp, name + ".pt")
        torch.save({**good_prior, **change}, p)
        cases.append((name, ["generate", "walk", "--prior", p, "--out", g] + SMALL, name + ".pt"))
        cases[-1] = cases[-1][:2] + (expect,)
    run = os.path.join(tmp, "judged")
    os.makedirs(run)
    with open(os.path.join(run, "metrics.json"), "w") as f:
        f.write("{}")
    cases.append(("eval-vposer-missing", ["eval", run, "--vposer", os.path.join(tmp, "no.ckpt")], "no.ckpt"))

    # output locations
    a_file = os.path.join(tmp, "a_file")
    with open(a_file, "w") as f:
        f.write("x")
    cases += [
        ("out-is-a-file", ["generate", "walk to the table", "--out", a_file] + SMALL, "a_file"),
        ("out-under-a-file", ["generate", "walk to the table", "--out", os.path.join(a_file, "run")] + SMALL, "a_file"),
        ("bind-out-is-a-folder", ["bind", good, "--out", tmp], tmp),
    ]
    return cases


class _Payload:
    """Unpickling this creates ``path``."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def _case_ids() -> list[str]:
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        return [c[0] for c in bad_inputs(tmp)]


def _run(argv) -> int:
    """main() as the shell sees it: argparse errors exit through SystemExit."""
    try:
        return main(argv)
    except SystemExit as e:
        return e.code


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bad")
    return {c[0]: c for c in bad_inputs(tmp)}


@pytest.mark.parametrize("case", _case_ids())
def test_bad_input_gives_one_line_naming_it(case, corpus, capsys):
    _, argv, expect = corpus[case]
    assert _run(argv) == 2
    assert not any(os.path.exists(os.path.join(os.path.dirname(a), "PWNED")) for a in argv if os.sep in a)
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert "Traceback" not in captured.err and "Traceback" not in captured.out
    assert len(err.splitlines()) == 1, err
    assert expect in err, err
    assert err.startswith("mi-msdi"), err


def test_library_errors_name_the_file(tmp_path):
    from mi_msdi.assets.gaussians import read_ply
    from mi_msdi.assets.ply import PLYError
    from mi_msdi.body.motion import MotionError, load_motion

    cases = {c[0]: c for c in bad_inputs(tmp_path)}
    for name in ("ply-truncated", "ply-header-fewer", "ply-scale-overflow"):
        path = cases[name][1][1]
        with pytest.raises(PLYError, match=os.path.basename(path)):
            read_ply(path)
    for name in ("motion-zero-6d", "motion-far", "motion-nan-betas", "motion-rate-vector"):
        path = os.path.join(cases[name][1][1], "motion.npz")
        with pytest.raises(MotionError, match="motion.npz"):
            load_motion(path)


def test_ply_body_longer_than_header_is_refused_but_good_files_load(tmp_path):
    from mi_msdi.assets.gaussians import read_ply
    from mi_msdi.assets.ply import PLYError

    good = str(tmp_path / "g.ply")
    write_ply(_cloud(), good)
    assert len(read_ply(good)) == 50
    with open(tmp_path / "long.ply", "wb") as f:
        f.write(open(good, "rb").read() + b"\x00" * 62)
    with pytest.raises(PLYError, match="header declares"):
        read_ply(str(tmp_path / "long.ply"))


# ---------------------------------------------------------------------------------------------
# output folders
# ---------------------------------------------------------------------------------------------


def _config(text="walk to the table"):
    return GenerateOptions(text).config()


def test_foreign_folder_and_foreign_entries_survive(tmp_path, capsys):
    out = tmp_path / "thesis"
    out.mkdir()
    (out / "chapter1.tex").write_text("years of work")
    assert main(["generate", "walk to the table", "--out", str(out), "--overwrite"] + SMALL) == 2
    assert "not written by mi_msdi" in capsys.readouterr().err
    assert (out / "chapter1.tex").read_text() == "years of work"
    assert not os.path.exists(str(out) + ".partial")

    # an earlier run with a final/ render in it: --overwrite refuses, the render stays
    run = tmp_path / "run"
    with RunFolder(str(run), _config()) as r:
        atomic_write_bytes(r.path("motion.npz"), b"old")
        r.commit()
    (run / "final").mkdir()
    (run / "final" / "0000.exr").write_bytes(b"render")
    with pytest.raises(ValueError, match="final.*never deletes"):
        with RunFolder(str(run), _config(), overwrite=True):
            pass
    assert (run / "final" / "0000.exr").read_bytes() == b"render"
    # without --overwrite an earlier run is never replaced
    (run / "final" / "0000.exr").unlink()
    (run / "final").rmdir()
    with pytest.raises(ValueError, match="--overwrite"):
        with RunFolder(str(run), _config()):
            pass
    # with it, it is
    with RunFolder(str(run), _config(), overwrite=True) as r:
        atomic_write_bytes(r.path("motion.npz"), b"new")
        r.commit()
    assert (run / "motion.npz").read_bytes() == b"new"
    assert json.loads((run / MARKER).read_text())["files"] == ["motion.npz"]


def test_partial_folder_is_touched_only_when_ours(tmp_path):
    out = tmp_path / "run"
    partial = tmp_path / "run.partial"
    partial.mkdir()
    (partial / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not an interrupted mi_msdi run"):
        with RunFolder(str(out), _config()):
            pass
    assert (partial / "notes.txt").read_text() == "mine"


def test_a_kill_while_the_partial_folder_is_made_leaves_nothing_that_blocks_a_rerun(tmp_path, monkeypatch):
    """CI caught Ctrl-C landing between mkdir DIR.partial and its marker: the rerun then refused
    the marker-less folder as not ours. The folder now appears with its marker or not at all."""
    out = tmp_path / "run"
    real = RunFolder._write_marker

    def killed(self, folder, status, files):
        raise KeyboardInterrupt

    monkeypatch.setattr(RunFolder, "_write_marker", killed)
    with pytest.raises(KeyboardInterrupt):
        with RunFolder(str(out), _config()):
            pass
    assert not (tmp_path / "run.partial").exists() and not out.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name != "run.lock"]  # the staging folder of the dead run
    monkeypatch.setattr(RunFolder, "_write_marker", real)
    with RunFolder(str(out), _config(), resume=True) as r:  # the rerun starts afresh and tidies up
        atomic_write_bytes(r.path("motion.npz"), b"x")
        r.commit()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run", "run.lock"]


def test_a_kill_while_a_failed_run_deletes_its_folder_leaves_nothing_that_blocks_a_rerun(tmp_path, monkeypatch):
    """CI caught Ctrl-C landing while a batch job that failed removed its DIR.partial: its marker
    was gone, the empty folder stayed, and the rerun refused it as not ours."""
    out = tmp_path / "run"
    real = os.rmdir

    def killed(path, *a, **k):  # the files go (the marker last), then the kill, before the folder goes
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "rmdir", killed)
    with pytest.raises(KeyboardInterrupt):
        with RunFolder(str(out), _config()):
            raise RuntimeError("the job failed")
    monkeypatch.setattr(os, "rmdir", real)
    assert not (tmp_path / "run.partial").exists() and not out.exists()
    with RunFolder(str(out), _config()) as r:  # the rerun starts afresh and tidies up
        atomic_write_bytes(r.path("motion.npz"), b"x")
        r.commit()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run", "run.lock"]
    (tmp_path / "old.partial").mkdir()  # an empty DIR.partial (left by earlier versions) holds nothing to lose
    with RunFolder(str(tmp_path / "old"), _config()) as r:
        r.commit()
    assert (tmp_path / "old" / MARKER).is_file() and not (tmp_path / "old.partial").exists()


def test_failed_run_leaves_no_half_written_output(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["generate", "levitate above the table", "--out", str(out)] + SMALL) == 2
    assert "does not understand" in capsys.readouterr().err
    assert not out.exists() and not (tmp_path / "run.partial").exists()


def test_resume_with_another_configuration_says_what_differs(tmp_path, capsys):
    out = tmp_path / "run"
    with RunFolder(
        str(out),
        GenerateOptions("walk to the table", **{"res": 16, "spp": 1, "count": 300, "render_every": 1000}).config(),
    ) as r:
        atomic_write_bytes(r.path("coarse.npz"), b"x")  # an interrupted run: not committed
    assert (tmp_path / "run.partial").is_dir()
    rc = main(["generate", "walk to the chair", "--out", str(out), "--resume"] + SMALL)
    err = capsys.readouterr().err
    assert rc == 2 and "instruction: 'walk to the table' -> 'walk to the chair'" in err, err


def test_runs_of_other_code_are_neither_resumed_nor_counted_done(tmp_path, capsys, monkeypatch):
    """The marker records the code that wrote it: after an edit of mi_msdi a resume is refused
    (naming both versions) and batch / eval --suite redo the job instead of keeping its stale result."""
    import mi_msdi.io as io_mod
    from mi_msdi.pipeline.batch import Job, is_done

    opts = GenerateOptions(
        "walk to the table", out=str(tmp_path / "run"), **{"res": 16, "spp": 1, "count": 300, "render_every": 1000}
    )
    with RunFolder(opts.out, opts.config()) as r:
        atomic_write_bytes(r.path("motion.npz"), b"x")
        r.commit()
    marker = json.loads((tmp_path / "run" / "run.json").read_text())
    assert marker["code"] == io_mod.code_version() and len(marker["code"]) == 12
    job = Job(id="run", options=opts)
    assert is_done(job)
    monkeypatch.setattr(io_mod, "code_version", lambda: "edited000000")
    monkeypatch.setattr("mi_msdi.pipeline.batch.code_version", lambda: "edited000000")
    assert not is_done(job)
    with RunFolder(str(tmp_path / "b"), opts.config()) as r:  # interrupted under the edited code
        atomic_write_bytes(r.path("coarse.npz"), b"x")
    monkeypatch.undo()
    with pytest.raises(OutputError, match="code edited000000 -> " + io_mod.code_version()):
        with RunFolder(str(tmp_path / "b"), opts.config(), resume=True):
            pass


def test_outputs_follow_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        atomic_write_bytes(str(tmp_path / "a.bin"), b"x")
        assert (os.stat(tmp_path / "a.bin").st_mode & 0o777) == 0o644
        os.umask(0o077)
        atomic_write_bytes(str(tmp_path / "b.bin"), b"x")
        assert (os.stat(tmp_path / "b.bin").st_mode & 0o777) == 0o600
    finally:
        os.umask(old)


# ---------------------------------------------------------------------------------------------
# one run per folder, and interrupts (real processes)
# ---------------------------------------------------------------------------------------------


def _spawn(args, **kw):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        CLI + args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, **kw
    )


def _wait_for(path, proc, limit=900):  # a hang guard, not a pace
    t0 = time.time()
    while not os.path.exists(path):
        if proc.poll() is not None:
            raise AssertionError(f"process ended early: {proc.communicate()}")
        if time.time() - t0 > limit:
            proc.kill()
            raise AssertionError(f"{path} did not appear")
        time.sleep(0.05)


@pytest.mark.e2e
def test_concurrent_runs_and_sigint_then_resume_equals_an_uninterrupted_run(tmp_path, capsys):
    args = ["generate", "walk to the table", "--iterations", "60"] + SMALL
    full, cut = str(tmp_path / "full"), str(tmp_path / "cut")
    a = _spawn(args + ["--out", full])
    _wait_for(os.path.join(full + ".partial", MARKER), a)
    # a second run into the same folder fails at once, naming the holder
    rc = main(args + ["--out", full])
    err = capsys.readouterr().err
    assert rc == 2 and f"another run (PID {a.pid})" in err, err
    assert a.poll() is None  # it failed at once: while the first run still holds the folder

    b = _spawn(args + ["--out", cut])
    _wait_for(os.path.join(cut + ".partial", "checkpoint.pt"), b)  # the optimisation is under way
    b.send_signal(signal.SIGINT)
    _, err_b = b.communicate(timeout=900)  # hang guards only: no wall-clock pace is asserted
    assert b.returncode == 130, err_b
    last = err_b.strip().splitlines()[-1]
    assert last.startswith("mi-msdi: interrupted (SIGINT) at MSDI iteration") and "--resume" in last, err_b
    assert "Traceback" not in err_b
    assert os.path.isfile(os.path.join(cut + ".partial", "checkpoint.pt")) and not os.path.exists(cut)

    assert a.wait(timeout=900) == 0, a.communicate()
    r = _spawn(args + ["--out", cut, "--resume"])
    _, err_r = r.communicate(timeout=900)
    assert r.returncode == 0, err_r
    xa = np.load(os.path.join(full, "motion.npz"))["X"]
    xb = np.load(os.path.join(cut, "motion.npz"))["X"]
    assert np.array_equal(xa, xb), np.abs(xa - xb).max()
