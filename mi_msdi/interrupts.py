"""Clean interrupts for long loops: SIGINT/SIGTERM are deferred to the next iteration boundary,
where the loop saves its state and raises :class:`Interrupted`.

Raising KeyboardInterrupt at an arbitrary bytecode (Python's default) can land between an
optimiser step and its bookkeeping, so the saved state would not be the state of any iteration.
Inside :func:`deferred` a signal only sets a flag; the loop polls ``pending()``.
"""

from __future__ import annotations

import contextlib
import signal
import threading


class Interrupted(KeyboardInterrupt):
    """A long job stopped on SIGINT/SIGTERM after saving what it needs to resume."""

    def __init__(self, message: str):
        super().__init__(message)
        self.message = message


class _Flag:
    def __init__(self):
        self.signum: int | None = None

    def __call__(self, signum, frame):
        self.signum = signum

    def pending(self) -> str | None:
        return None if self.signum is None else signal.Signals(self.signum).name


@contextlib.contextmanager
def deferred():
    """Within the block SIGINT and SIGTERM set a flag (``flag.pending()`` -> 'SIGINT'/None)
    instead of raising. Outside the main thread signals cannot be caught: the flag stays unset."""
    flag = _Flag()
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return
    old = {s: signal.signal(s, flag) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield flag
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def terminate_as_interrupt() -> None:
    """Make SIGTERM raise KeyboardInterrupt (as SIGINT does), so that ``kill PID`` ends a job
    through the same clean path as Ctrl-C. Call once from the command-line entry point."""

    def handler(signum, frame):
        raise KeyboardInterrupt("SIGTERM")

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, handler)
