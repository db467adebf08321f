"""`mi-msdi demo`: the keyframed sweep rendered from four views, options from DemoOptions."""

import os

import numpy as np

from mi_msdi.cli import main


def test_demo_writes_its_views(tmp_path):
    out = str(tmp_path / "demo")
    assert main(["demo", "--out", out, "--frames", "3", "--res", "32", "--spp", "1", "--count", "300", "--quiet"]) == 0
    names = set(os.listdir(out))
    assert {"motion.npz", "frame0000_view0.exr", "contact_sheet.png"} <= names
    assert {f"view{v}.mp4" for v in range(4)} <= names
    assert len(np.load(os.path.join(out, "motion.npz"))["X"]) == 3


def test_demo_bad_options_are_one_line(capsys):
    assert main(["demo", "--aspect", "wide", "--out", "unused"]) != 0
    err = capsys.readouterr().err
    assert "--aspect 'wide'" in err and len(err.strip().splitlines()) == 1
    assert main(["demo", "--res", "4", "--out", "unused"]) != 0
    assert "res = 4" in capsys.readouterr().err
