"""The code passes the linter configured in pyproject.toml (ruff: pyflakes' errors and syntax) and
keeps the formatter's layout (`make format`)."""

import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


LINTED = ["mi_msdi", "tests", "bench", "scripts", "notebooks/make_notebooks.py"]  # as the Makefile's


def _ruff(*args):
    return subprocess.run(
        [sys.executable, "-m", "ruff", *args, "--no-cache", *LINTED],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_ruff_check_passes():
    out = _ruff("check")
    assert out.returncode == 0, out.stdout + out.stderr


def test_the_code_keeps_the_formatters_layout():
    out = _ruff("format", "--check")
    assert out.returncode == 0, "run `make format`:\n" + out.stdout + out.stderr


def test_ruff_finds_what_it_is_configured_to_find(tmp_path):
    """The configuration is read and flags an unused import (so a pass means something)."""
    bad = tmp_path / "bad.py"
    bad.write_text("import os\n")
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "ruff",
            "check",
            "--no-cache",
            "--config",
            os.path.join(ROOT, "pyproject.toml"),
            str(bad),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 1 and "F401" in out.stdout, out.stdout + out.stderr
