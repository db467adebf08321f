"""Progress of long work: a live bar on a terminal, a few plain lines in a log.

``progress(total, desc, unit)`` returns a tqdm bar when standard error is a terminal. Otherwise
(output redirected to a file, CI, a notebook's captured stream) redrawing a bar writes one line per
update into the log — hundreds of carriage-return redraws per run — so it returns
:class:`LogProgress` instead: the same small interface (``update``, ``set_postfix``, ``close``,
a context manager), writing one line each time another tenth of the work is done, and one at the
end. ``enabled=False`` gives a bar that writes nothing.
"""

from __future__ import annotations

import sys
import time

STEPS = 10  # lines per job in a log


class LogProgress:
    """Progress as log lines: ``desc: 30% (45/150 it, 4.1 s, 11.0 it/s) key=value ...``."""

    def __init__(self, total: int, desc: str, unit: str, initial: int = 0, stream=None, enabled: bool = True):
        self.total, self.desc, self.unit = max(int(total), 0), desc, unit
        self.n = int(initial)
        self.stream, self.enabled = stream, enabled
        self.postfix = ""
        self._t0, self._start = time.monotonic(), self.n
        self._next = self._tenth_after(self.n)

    def _tenth_after(self, n: int) -> int:
        """The first count that completes another tenth past ``n``."""
        if self.total == 0:
            return 1
        k = n * STEPS // self.total + 1
        return -(-k * self.total // STEPS)  # ceil(k * total / STEPS)

    def _line(self) -> str:
        dt = time.monotonic() - self._t0
        rate = (self.n - self._start) / dt if dt > 0 else 0.0
        pct = 100 * self.n // self.total if self.total else 100
        tail = f" {self.postfix}" if self.postfix else ""
        return f"{self.desc}: {pct}% ({self.n}/{self.total} {self.unit}, {dt:.1f} s, {rate:.3g} {self.unit}/s){tail}"

    def _write(self) -> None:
        if self.enabled:
            stream = self.stream or sys.stderr
            stream.write(self._line() + "\n")
            stream.flush()

    def update(self, n: int = 1) -> None:
        self.n += n
        if self.n >= self._next and self.n < self.total:
            self._write()
            self._next = self._tenth_after(self.n)

    def refresh(self) -> None:
        """After a change of ``total`` (as tqdm's ``refresh``): the next line at the next tenth."""
        self._next = self._tenth_after(self.n)

    def set_postfix(self, values: dict | None = None, **kw) -> None:
        self.postfix = " ".join(f"{k}={v}" for k, v in {**(values or {}), **kw}.items())

    def close(self) -> None:
        if self.total and self.n >= self.total:
            self._write()
        self.enabled = False  # once

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def on_terminal(stream=None) -> bool:
    s = stream or sys.stderr
    return bool(getattr(s, "isatty", lambda: False)())


def progress(total: int, desc: str, unit: str = "it", initial: int = 0, enabled: bool = True, leave: bool = True):
    """A tqdm bar on a terminal, else a :class:`LogProgress` (see the module docstring)."""
    if enabled and on_terminal():
        from tqdm import tqdm

        return tqdm(total=total, initial=initial, desc=desc, unit=unit, leave=leave)
    return LogProgress(total, desc, unit, initial=initial, enabled=enabled and leave)
