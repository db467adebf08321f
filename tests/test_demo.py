"""`mi-msdi demo`: the keyframed sweep rendered from four views, options from DemoOptions."""

import os

import numpy as np
import pytest

from mi_msdi.cli import main


def test_demo_writes_its_views(tmp_path):
    out = str(tmp_path / "demo")
    assert main(["demo", "--out", out, "--frames", "3", "--res", "32", "--spp", "1", "--count", "300", "--quiet"]) == 0
    names = set(os.listdir(out))
    assert {"motion.npz", "frame0000_view0.exr", "contact_sheet.png"} <= names
    assert {f"view{v}.mp4" for v in range(4)} <= names
    assert len(np.load(os.path.join(out, "motion.npz"))["X"]) == 3


def test_demo_takes_the_aspect_as_generate_does(tmp_path):
    """--aspect is a ratio written as width:height for the demo too (one type for every command)."""
    from mi_msdi.render.images import read_exr

    out = str(tmp_path / "demo")
    assert (
        main(
            [
                "demo",
                "--out",
                out,
                "--frames",
                "1",
                "--res",
                "32",
                "--spp",
                "1",
                "--count",
                "300",
                "--quiet",
                "--aspect",
                "1:1",
            ]
        )
        == 0
    )
    assert read_exr(os.path.join(out, "frame0000_view0.exr"))["R"].shape == (32, 32)


def test_demo_bad_options_are_one_line(capsys):
    from mi_msdi.pipeline.demo import DemoOptions

    with pytest.raises(SystemExit) as e:  # an argparse type, as for generate and render
        main(["demo", "--aspect", "wide", "--out", "unused"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "--aspect: 'wide': give width:height" in err[-1] and not any("Traceback" in line for line in err)
    with pytest.raises(SystemExit) as e:  # the field's bounds, checked as the flag is parsed
        main(["demo", "--res", "4", "--out", "unused"])
    assert e.value.code == 2 and "argument --res: 4: expected an integer >= 8" in capsys.readouterr().err
    with pytest.raises(ValueError, match="demo: res = 4: expected an integer >= 8"):
        DemoOptions(res=4)
