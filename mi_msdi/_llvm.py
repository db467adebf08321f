"""Find a libLLVM that Dr.Jit 1.5's LLVM backend can use, *before* Dr.Jit starts.

Dr.Jit 1.5 needs libLLVM >= 16. With LLVM 14 or 15 (Debian 12's defaults) it does not fail
cleanly: the first kernel aborts the whole process with
``LLVM ERROR: Cannot select ... fminimum``. Dr.Jit picks the library it finds first (the
environment variable ``DRJIT_LIBLLVM_PATH``, else ``libLLVM.so``, else a glob over the system
library folders), so this module chooses the newest suitable one itself and points
``DRJIT_LIBLLVM_PATH`` at it. It must run before ``import drjit``; ``mi_msdi/__init__.py`` does
that.
"""

from __future__ import annotations

import glob
import os
import re
import sys

MIN_LLVM_MAJOR = 16
APT_HINT = "install it with `apt-get install libllvm19` (Debian/Ubuntu) or set DRJIT_LIBLLVM_PATH"

SEARCH_DIRS = (
    "/usr/lib/x86_64-linux-gnu",
    "/usr/lib/aarch64-linux-gnu",
    "/usr/lib64",
    "/usr/lib",
    "/usr/local/lib",
    "/opt/homebrew/opt/llvm/lib",
    "/usr/local/opt/llvm/lib",
)


class LLVMNotFoundError(ImportError):
    """No libLLVM >= 16 is available for Dr.Jit's LLVM backend."""


def llvm_major(path: str) -> int | None:
    """Major version encoded in a libLLVM file name, e.g. 19 for ``libLLVM.so.19.1`` or
    ``libLLVM-19.so``; None when the name carries no version."""
    name = os.path.basename(path)
    m = (
        re.match(r"libLLVM[-.]?(\d+)", name)
        or re.search(r"\.so\.(\d+)", name)
        or re.search(r"\.(\d+)(?:\.\d+)*\.dylib$", name)
    )
    return int(m.group(1)) if m else None


def candidates(dirs: tuple[str, ...] = SEARCH_DIRS) -> list[tuple[int, str]]:
    """All versioned libLLVM shared libraries in ``dirs`` as (major, path), newest first."""
    found: dict[str, tuple[int, str]] = {}
    for d in dirs:
        for path in glob.glob(os.path.join(d, "libLLVM*.so*")) + glob.glob(os.path.join(d, "libLLVM*.dylib")):
            major = llvm_major(path)
            if major is None:
                continue
            real = os.path.realpath(path)
            if os.path.exists(real) and real not in found:
                found[real] = (major, path)
    return sorted(found.values(), key=lambda mp: (-mp[0], mp[1]))


def ensure_llvm(environ: dict = os.environ, dirs: tuple[str, ...] = SEARCH_DIRS) -> str | None:
    """Before Dr.Jit is imported, point ``DRJIT_LIBLLVM_PATH`` at a libLLVM >= 16 (see
    :func:`choose_llvm`). Does nothing once Dr.Jit is imported (it has chosen already)."""
    if "drjit" in sys.modules:
        return environ.get("DRJIT_LIBLLVM_PATH")
    return choose_llvm(environ, dirs)


def choose_llvm(environ: dict, dirs: tuple[str, ...] = SEARCH_DIRS) -> str | None:
    """Point ``environ['DRJIT_LIBLLVM_PATH']`` at a libLLVM >= 16 and return its path.

    A user-set ``DRJIT_LIBLLVM_PATH`` is respected when its version is suitable (or unknown).
    Raises :class:`LLVMNotFoundError` naming the apt package when only older versions exist.
    Returns None (and changes nothing) when no libLLVM exists at all (the CUDA backend may
    still work; ``mi_msdi.set_variant`` reports a missing LLVM backend later).
    """
    user = environ.get("DRJIT_LIBLLVM_PATH")
    if user:
        major = llvm_major(user)
        if not os.path.exists(user):
            raise LLVMNotFoundError(f"DRJIT_LIBLLVM_PATH={user} does not exist; {APT_HINT}.")
        if major is not None and major < MIN_LLVM_MAJOR:
            raise LLVMNotFoundError(
                f"DRJIT_LIBLLVM_PATH={user} is LLVM {major}, but Dr.Jit 1.5 needs LLVM >= "
                f"{MIN_LLVM_MAJOR} (older versions abort with 'Cannot select ... fminimum'); {APT_HINT}."
            )
        return user
    libs = candidates(dirs)
    if not libs:
        return None
    major, path = libs[0]
    if major < MIN_LLVM_MAJOR:
        have = ", ".join(sorted({str(m) for m, _ in libs}))
        raise LLVMNotFoundError(
            f"only libLLVM {have} found, but Dr.Jit 1.5's LLVM backend needs LLVM >= {MIN_LLVM_MAJOR} "
            f"(older versions abort the interpreter with 'Cannot select ... fminimum'); {APT_HINT}."
        )
    environ["DRJIT_LIBLLVM_PATH"] = path
    return path


if __name__ == "__main__":  # used by scripts/setup.sh before any package is installed
    libs = candidates()
    best = libs[0] if libs else None
    if best and best[0] >= MIN_LLVM_MAJOR:
        print(f"libLLVM {best[0]}: {best[1]}")
        sys.exit(0)
    print("no libLLVM >= 16 found" + (f" (have {', '.join(str(m) for m, _ in libs)})" if libs else ""))
    sys.exit(1)
