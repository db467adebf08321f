#!/usr/bin/env bash
# Idempotent set-up of a fresh machine: libLLVM >= 16 for Dr.Jit, a virtual environment, the
# local CPU build of torch, then mi_msdi with its test extras. Re-running does nothing when
# nothing changed (a stamp holds the hash of pyproject.toml and this script).
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
PYTHON=${PYTHON:-python3}
TORCH_PIN=${TORCH_PIN:-torch==2.13.0}

# 1. Dr.Jit 1.5's LLVM backend needs libLLVM >= 16 (LLVM 14/15 abort with "Cannot select ... fminimum").
if ! "$PYTHON" mi_msdi/_llvm.py >/dev/null; then
    if command -v apt-get >/dev/null && [ "$(id -u)" = 0 ]; then
        echo "setup: installing libllvm19 (Dr.Jit needs libLLVM >= 16)"
        apt-get update -qq >/dev/null
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19 >/dev/null
    else
        echo "setup: no libLLVM >= 16 found; install it (Debian/Ubuntu: sudo apt-get install libllvm19)" >&2
        exit 1
    fi
fi
"$PYTHON" mi_msdi/_llvm.py

# 2. Virtual environment.
[ -x "$VENV/bin/python" ] || "$PYTHON" -m venv "$VENV"

# 3. Packages: torch pinned first (a local CPU build here; an unpinned torch pulls CUDA wheels).
stamp="$VENV/.mi_msdi-setup"
want=$(cat pyproject.toml scripts/setup.sh | sha256sum | cut -d' ' -f1)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ] || ! "$VENV/bin/python" -c "import mi_msdi" 2>/dev/null; then
    "$VENV/bin/python" -m pip install -q --upgrade pip 2>&1 | grep -v "^WARNING: Location" || true
    "$VENV/bin/python" -m pip install -q "$TORCH_PIN" 2>&1 | grep -v "^WARNING: Location" || true
    "$VENV/bin/python" -m pip install -q -e ".[test,denoise,batch]" 2>&1 | grep -v "^WARNING: Location" || true
    "$VENV/bin/python" -c "import mi_msdi, torch; print('setup: mi_msdi', mi_msdi.__version__, 'torch', torch.__version__)"
    echo "$want" > "$stamp"
fi
