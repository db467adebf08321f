import os
import subprocess
import sys

import pytest

from mi_msdi._llvm import LLVMNotFoundError, choose_llvm, llvm_major


@pytest.mark.parametrize(
    "name,major",
    [
        ("libLLVM-14.so.1", 14),
        ("libLLVM.so.19.1", 19),
        ("libLLVM-19.so", 19),
        ("libLLVM-15.0.7.so", 15),
        ("libLLVM.so", None),
    ],
)
def test_version_from_name(name, major):
    assert llvm_major(name) == major


def _fake(tmp_path, *names):
    for n in names:
        (tmp_path / n).write_bytes(b"")
    return (str(tmp_path),)


def test_picks_newest_suitable(tmp_path):
    dirs = _fake(tmp_path, "libLLVM-14.so.1", "libLLVM-15.so.1", "libLLVM.so.19.1")
    env = {}
    assert choose_llvm(env, dirs).endswith("libLLVM.so.19.1")
    assert env["DRJIT_LIBLLVM_PATH"].endswith("libLLVM.so.19.1")


def test_old_llvm_only_gives_clear_error(tmp_path):
    dirs = _fake(tmp_path, "libLLVM-14.so.1", "libLLVM-15.so.1")
    env = {}
    with pytest.raises(LLVMNotFoundError, match="libllvm19") as e:
        choose_llvm(env, dirs)
    assert "14, 15" in str(e.value) and ">= 16" in str(e.value)
    assert "DRJIT_LIBLLVM_PATH" not in env


def test_user_choice_respected_or_refused(tmp_path):
    (tmp_path / "libLLVM.so.18").write_bytes(b"")
    env = {"DRJIT_LIBLLVM_PATH": str(tmp_path / "libLLVM.so.18")}
    assert choose_llvm(env, ()) == str(tmp_path / "libLLVM.so.18")
    with pytest.raises(LLVMNotFoundError, match="does not exist"):
        choose_llvm({"DRJIT_LIBLLVM_PATH": str(tmp_path / "nope.so")}, ())


def test_import_with_old_llvm_env_fails_cleanly(tmp_path):
    """A user pointing DRJIT_LIBLLVM_PATH at LLVM 14 gets an ImportError, not an aborted process."""
    lib = "/usr/lib/x86_64-linux-gnu/libLLVM-14.so.1"
    fake = tmp_path / "libLLVM-14.so.1"
    fake.write_bytes(b"")
    env = dict(os.environ, DRJIT_LIBLLVM_PATH=lib if os.path.exists(lib) else str(fake))
    out = subprocess.run(
        [sys.executable, "-c", "import mi_msdi; mi_msdi.init()"], capture_output=True, text=True, env=env, timeout=120
    )
    assert out.returncode != 0
    assert "LLVMNotFoundError" in out.stderr and "libllvm19" in out.stderr
    assert "LLVM ERROR" not in out.stderr  # the abort Dr.Jit would give


def test_error_type_is_import_error():
    assert issubclass(LLVMNotFoundError, ImportError)
