"""Progress output: a bar on a terminal, one line per tenth of the work in a log."""

import pytest
import io
import subprocess
import sys

from mi_msdi.progress import LogProgress, progress


def test_log_progress_writes_a_line_per_tenth():
    out = io.StringIO()
    with LogProgress(150, "MSDI", "it", stream=out) as bar:
        for _ in range(150):
            bar.update()
            bar.set_postfix({"msds": "1.2"})
    lines = out.getvalue().splitlines()
    assert len(lines) == 10 and "\r" not in out.getvalue()
    assert [ln.split(": ")[1].split("%")[0] for ln in lines] == [str(p) for p in range(10, 101, 10)]
    assert lines[-1].startswith("MSDI: 100% (150/150 it,") and lines[-1].endswith("msds=1.2")


def test_log_progress_few_items_resumed_and_disabled():
    out = io.StringIO()
    with LogProgress(3, "render", "img", stream=out) as bar:
        for _ in range(3):
            bar.update()
    assert [ln.split("%")[0] for ln in out.getvalue().splitlines()] == ["render: 33", "render: 66", "render: 100"]
    out = io.StringIO()
    with LogProgress(100, "MSDI", "it", initial=50, stream=out) as bar:  # resumed half way
        for _ in range(50):
            bar.update()
    assert len(out.getvalue().splitlines()) == 5
    out = io.StringIO()
    with LogProgress(100, "x", "it", stream=out, enabled=False) as bar:
        bar.update(100)
    assert out.getvalue() == ""


@pytest.mark.integration
def test_no_bar_redraws_in_a_log():
    """Standard error redirected (as in CI or `make demo > log`): plain lines, no carriage returns."""
    code = (
        "from mi_msdi.progress import progress\n"
        "with progress(40, 'work', 'it') as bar:\n"
        "    for _ in range(40): bar.update()\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "\r" not in r.stderr and len(r.stderr.splitlines()) == 10
    assert type(progress(1, "x")).__name__ == "LogProgress"  # pytest captures stderr: not a terminal
