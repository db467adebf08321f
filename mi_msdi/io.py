"""File output that never loses a user's data: atomic writes and run folders.

- :func:`atomic_write` / :func:`atomic_write_bytes`: a temporary file in the target's folder,
  then ``os.replace``; readers never see a half-written file, a failure leaves nothing behind,
  and the file's mode follows the umask (0644 with the usual 022) like any other writer.
- :class:`RunFolder`: the output folder of a job (``mi-msdi generate --out DIR``). The job writes
  into ``DIR.partial/`` and renames it into place when it is complete. Both folders carry a marker
  (``run.json``: what wrote it, the job's configuration, the files it made), and a folder is only
  ever replaced or deleted when its marker says it is ours; an existing ``DIR`` is replaced only
  with ``overwrite=True`` and never when it holds entries the run did not make (e.g. ``final/``
  from ``render --final``). One job per folder at a time: a lock (``DIR.lock``, ``filelock``)
  makes a second job fail at once, naming the holder's PID. The marker also records the code
  that wrote it (:func:`code_version`): a run is resumed, or counted as done by ``batch`` and
  ``eval --suite``, only by the same code.
"""

from __future__ import annotations

import functools
import glob
import hashlib
import json
import os
import shutil
import tempfile
import time
from .errors import UserError

MARKER = "run.json"
MARKER_KIND = "mi_msdi run"
BATCH_MARKER = "batch.json"
BATCH_KIND = "mi_msdi batch"
RESUMABLE = ("checkpoint.pt", "coarse.npz")  # a failed run's .partial is kept only when it holds these


class OutputError(UserError):
    """An output folder cannot be used (not ours, busy, unwritable)."""


@functools.cache
def code_version() -> str:
    """A short hash of the installed mi_msdi: its source files and shipped data (prior, judge;
    not its Markdown documents), so that results of edited code are never taken for this code's."""
    root = os.path.dirname(os.path.abspath(__file__))
    h = hashlib.sha256()
    for dp, dirs, files in sorted(os.walk(root)):
        dirs[:] = sorted(d for d in dirs if d != "__pycache__")
        for f in sorted(files):
            if f.endswith((".pyc", ".pyo", ".md")):
                continue
            path = os.path.join(dp, f)
            h.update(os.path.relpath(path, root).encode())
            with open(path, "rb") as fh:
                h.update(hashlib.sha256(fh.read()).digest())
    return h.hexdigest()[:12]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: str, writer) -> None:
    """Call ``writer(tmp_path)`` on a temporary file in the same folder (keeping the extension,
    so format-sniffing writers work), then rename it to ``path``."""
    folder = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        raise OutputError(f"{path}: is a folder; give a file name")
    try:
        os.makedirs(folder, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=os.path.splitext(path)[1], dir=folder)
    except OSError as e:
        raise OutputError(f"{path}: cannot write here ({e.strerror or e}); choose a writable location") from None
    os.close(fd)
    try:
        writer(tmp)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp creates 0600
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: str, payload: bytes) -> None:
    """Write ``payload`` to ``path`` atomically (see :func:`atomic_write`)."""

    def write(tmp):
        with open(tmp, "wb") as f:
            f.write(payload)

    atomic_write(path, write)


def read_json(path: str, what: str = "JSON file"):
    """Parse a JSON file; a corrupt one is a one-line error naming the file."""
    try:
        with open(path) as f:
            return json.load(f)
    except OSError as e:
        raise UserError(f"{path}: cannot read the {what} ({e.strerror or e})") from None
    except ValueError as e:
        raise UserError(f"{path}: the {what} is not valid JSON ({e}); regenerate it") from None


def read_marker(folder: str) -> dict | None:
    """The marker of a folder mi_msdi wrote, or None when the folder is not one of ours."""
    try:
        with open(os.path.join(folder, MARKER)) as f:
            m = json.load(f)
    except (OSError, ValueError):
        return None
    return m if isinstance(m, dict) and m.get("kind") == MARKER_KIND else None


def config_differences(old: dict, new: dict, prefix: str = "") -> list[str]:
    """Human-readable differences between two JSON-like configurations (``key: old -> new``)."""
    out = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k, "<unset>"), new.get(k, "<unset>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += config_differences(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(f"{prefix}{k}: {a!r} -> {b!r}")
    return out


def _empty_dir(path: str) -> bool:
    return os.path.isdir(path) and not os.path.islink(path) and not os.listdir(path)


def folder_tree(folder: str) -> list[str]:
    """Every entry below ``folder`` (files, folders, links; links not followed) as a relative
    path with ``/``, sorted; the marker itself left out."""
    out = []
    for dp, dirs, files in os.walk(folder):
        rel = os.path.relpath(dp, folder)
        for name in dirs + files:
            path = name if rel == "." else f"{rel}/{name}".replace(os.sep, "/")
            if path != MARKER:
                out.append(path)
    return sorted(out)


def foreign_entries(folder: str, marker: dict) -> list[str]:
    """The entries below ``folder`` that the run its ``marker`` describes did not write. The
    marker's ``tree`` lists every path the run made; a marker of an earlier mi_msdi lists only the
    top level (``files``): below it, an entry counts as the run's only when it is no newer than
    the marker itself."""
    tree = marker.get("tree")
    if isinstance(tree, list):
        ours = set(tree)
        return [e for e in folder_tree(folder) if e not in ours]
    ours = set(marker.get("files", []))
    try:
        written = os.stat(os.path.join(folder, MARKER)).st_mtime
    except OSError:
        written = 0.0
    entries = folder_tree(folder)
    newer = {e for e in entries if "/" in e and os.lstat(os.path.join(folder, e)).st_mtime > written + 1.0}
    foreign = []
    for e in entries:
        if e.split("/")[0] not in ours:
            foreign.append(e)
        elif e in newer:  # a folder's time moves when a file is added to it: it is the user's only if all of it is new
            p = os.path.join(folder, e)
            inside = [x for x in entries if x.startswith(e + "/")]
            if not (os.path.isdir(p) and not os.path.islink(p)) or all(x in newer for x in inside):
                foreign.append(e)
    return foreign


def remove_ours(path: str) -> None:
    """Delete a folder of ours (it carries our marker, or is empty), its marker last, so that a
    kill midway leaves a folder still marked as ours (which a later run may clear) rather than an
    unmarked one it must leave alone."""
    if os.path.islink(path) or not os.path.isdir(path):
        return
    for entry in os.listdir(path):
        if entry == MARKER:
            continue
        p = os.path.join(path, entry)
        if os.path.isdir(p) and not os.path.islink(p):
            shutil.rmtree(p, ignore_errors=True)
        else:
            try:
                os.remove(p)
            except OSError:
                pass
    try:
        if os.path.exists(os.path.join(path, MARKER)):
            os.remove(os.path.join(path, MARKER))
        os.rmdir(path)
    except OSError:
        pass


class RunFolder:
    """The output folder of one job; use as a context manager around the job.

    >>> with RunFolder("out/run", config, overwrite=False, resume=False) as run:
    ...     write(run.path("motion.npz"))   # into out/run.partial/
    ...     run.commit()                    # out/run.partial -> out/run

    Leaving the block without :meth:`commit` keeps ``DIR.partial/`` for ``resume=True`` after an
    interrupt, or after an error once it holds resumable state (``RESUMABLE``); otherwise it is
    removed. ``config`` (JSON-serialisable) is stored in the marker; resuming with a
    different configuration is refused with the list of differences.
    """

    def __init__(
        self,
        out: str,
        config: dict,
        overwrite: bool = False,
        resume: bool = False,
        log=print,
        command: str = "mi-msdi generate",
    ):
        # a link given as --out: the run goes into the folder it names, the link stays as it is
        self.final = os.path.realpath(out.rstrip("/") or ".")
        self.work = self.final + ".partial"
        self.config = json.loads(json.dumps(config))  # tuples -> lists, as the marker stores them
        self.overwrite, self.resume, self.log, self.command = overwrite, resume, log, command
        self._lock = None
        self.committed = False

    # -- checks that run before any long work --------------------------------------------------
    def _check_final(self) -> None:
        f = self.final
        if os.path.lexists(f) and not os.path.isdir(f):
            raise OutputError(f"--out {f}: exists and is not a folder; choose another --out")
        if not os.path.isdir(f):
            parent = os.path.dirname(f)
            if os.path.exists(parent) and not os.path.isdir(parent):
                raise OutputError(f"--out {f}: {parent} is not a folder; choose another --out")
            return
        entries = [e for e in os.listdir(f)]
        if not entries:
            return  # an empty folder: nothing to lose
        marker = read_marker(f)
        if marker is None:
            raise OutputError(
                f"--out {f}: the folder exists and was not written by mi_msdi (no {MARKER}); "
                "nothing was changed: choose a new --out"
            )
        if not self.overwrite:
            raise OutputError(f"--out {f}: holds an earlier run; pass --overwrite to replace it, or choose a new --out")
        foreign = foreign_entries(f, marker)
        if foreign:
            more = f" and {len(foreign) - 5} more" if len(foreign) > 5 else ""
            raise OutputError(
                f"--out {f}: holds {', '.join(foreign[:5])}{more}, which the earlier run did not "
                "write; move them away (or choose a new --out): --overwrite never deletes them"
            )

    def check(self) -> None:
        """The checks of entering, without creating or locking anything: call it before slow
        input loading so a bad ``--out`` fails at once."""
        self._check_final()
        w = self.work
        if os.path.lexists(w) and not _empty_dir(w) and (not os.path.isdir(w) or read_marker(w) is None):
            raise OutputError(
                f"{w}: exists and is not an interrupted mi_msdi run (no {MARKER}); move it away or choose another --out"
            )

    def _prepare_work(self) -> None:
        w = self.work
        if _empty_dir(w):  # nothing in it to lose (a run killed while it deleted its own)
            os.rmdir(w)
        if os.path.lexists(w):
            marker = read_marker(w) if os.path.isdir(w) else None
            if marker is None:
                raise OutputError(
                    f"{w}: exists and is not an interrupted mi_msdi run (no {MARKER}); "
                    "move it away or choose another --out"
                )
            if self.resume:
                diff = config_differences(marker.get("config", {}), self.config)
                if marker.get("code") != code_version():
                    diff.append(f"mi_msdi's code {marker.get('code')} -> {code_version()}")
                if diff:
                    raise OutputError(
                        f"--resume: {w} was started with another configuration ("
                        + "; ".join(diff)
                        + "); rerun with the same options, or without --resume"
                    )
                return
            self.log(f"discarding the interrupted run in {w} (use --resume to continue it)")
            remove_ours(w)
        elif self.resume:
            self.log(f"--resume: no interrupted run in {w}; starting afresh")
        # the folder appears with its marker or not at all: a kill between mkdir and the marker
        # would leave a DIR.partial that no later run may touch (we hold the lock, so any
        # DIR.partial.new-* is a dead run's)
        for stale in glob.glob(glob.escape(w) + ".new-*") + glob.glob(glob.escape(w) + ".discard-*"):
            if _empty_dir(stale) or read_marker(stale) is not None:  # a user's folder of that name stays
                remove_ours(stale)
        staging = f"{w}.new-{os.getpid()}"
        try:
            os.makedirs(staging)
            self._write_marker(staging, status="partial", files=[])
            os.rename(staging, w)
        except OSError as e:
            remove_ours(staging)
            raise OutputError(f"--out {self.final}: cannot create {w} ({e.strerror or e})") from None

    def _write_marker(self, folder: str, status: str, files: list[str], tree: list[str] | None = None) -> None:
        atomic_write_bytes(
            os.path.join(folder, MARKER),
            json.dumps(
                {
                    "kind": MARKER_KIND,
                    "command": self.command,
                    "status": status,
                    "pid": os.getpid(),
                    "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                    "code": code_version(),
                    "config": self.config,
                    "files": files,
                    "tree": tree if tree is not None else files,
                },
                indent=1,
            ).encode(),
        )

    def __enter__(self) -> "RunFolder":
        from filelock import FileLock, Timeout

        self._check_final()
        parent = os.path.dirname(self.final)
        try:
            os.makedirs(parent, exist_ok=True)
            lock = FileLock(self.final + ".lock", timeout=0)
            lock.acquire()
        except Timeout:
            holder = (read_marker(self.work) or {}).get("pid", "unknown")
            raise OutputError(
                f"--out {self.final}: another run (PID {holder}) is writing there; wait for it or choose another --out"
            ) from None
        except OSError as e:
            raise OutputError(f"--out {self.final}: cannot write in {parent} ({e.strerror or e})") from None
        self._lock = lock
        try:
            self._prepare_work()
        except BaseException:
            self._release()
            raise
        return self

    def path(self, *name: str) -> str:
        return os.path.join(self.work, *name)

    def commit(self) -> str:
        """Rename the finished ``DIR.partial`` into place (replacing an earlier run of ours)."""
        files = sorted(e for e in os.listdir(self.work) if e != MARKER)
        self._write_marker(self.work, status="complete", files=files, tree=folder_tree(self.work))
        self._check_final()  # the folder may have changed while we ran
        old = None
        if os.path.isdir(self.final):
            old = f"{self.final}.old-{os.getpid()}"
            os.replace(self.final, old)
        os.replace(self.work, self.final)
        if old is not None:
            remove_ours(old)
        self.committed = True
        return self.final

    def _release(self) -> None:
        if self._lock is not None:
            self._lock.release()  # the empty DIR.lock stays: unlinking it would race other runs
            self._lock = None

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if (
                exc_type is not None
                and not issubclass(exc_type, KeyboardInterrupt)
                and not self.committed
                and not any(os.path.exists(self.path(f)) for f in RESUMABLE)
            ):
                # nothing to resume: leave no half-written output; renamed first, so that a kill
                # while deleting leaves no DIR.partial without its marker (the next run clears it)
                trash = f"{self.work}.discard-{os.getpid()}"
                try:
                    os.replace(self.work, trash)
                except OSError:
                    trash = self.work
                remove_ours(trash)
        finally:
            self._release()


def claim_batch_folder(out: str, command: str) -> None:
    """Make ``out`` a batch folder of ours, or refuse with a one-line :class:`OutputError`: it
    may not exist yet, be empty, carry our batch marker (``batch.json``), or be a batch folder of
    an earlier mi_msdi (only its summaries, ``summary.*`` and ``suite.*``, and run folders of ours, with their
    ``.partial``/``.lock`` companions). A batch writes its summaries there and its jobs into
    subfolders, each a :class:`RunFolder`; a user's folder is never written into."""
    out = os.path.abspath(out)
    if os.path.lexists(out) and not os.path.isdir(out):
        raise OutputError(f"--out {out}: exists and is not a folder; choose another --out")
    if os.path.isdir(out) and os.listdir(out):
        m = read_json_quiet(os.path.join(out, BATCH_MARKER))
        if not (isinstance(m, dict) and m.get("kind") == BATCH_KIND):

            def ours(entry: str) -> bool:
                p = os.path.join(out, entry)
                if entry in ("summary.md", "summary.csv", "suite.md", "suite.csv", "suite.json"):
                    return True
                base = entry.removesuffix(".lock").removesuffix(".partial")
                if entry.endswith(".lock") and os.path.isfile(p) and os.path.getsize(p) == 0:
                    return os.path.isdir(os.path.join(out, base)) or os.path.isdir(os.path.join(out, base + ".partial"))
                return os.path.isdir(p) and not os.path.islink(p) and read_marker(p) is not None

            foreign = sorted(e for e in os.listdir(out) if not ours(e))
            if foreign:
                raise OutputError(
                    f"--out {out}: the folder exists and is not an mi_msdi batch folder (it holds "
                    f"{', '.join(foreign[:5])}); nothing was changed: choose a new --out"
                )
    os.makedirs(out, exist_ok=True)
    atomic_write_bytes(
        os.path.join(out, BATCH_MARKER),
        json.dumps({"kind": BATCH_KIND, "command": command, "code": code_version()}, indent=1).encode(),
    )


def read_json_quiet(path: str):
    """A JSON file's data, or None when it is missing or not JSON."""
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None
