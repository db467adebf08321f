"""mi_msdi: zero-shot, object-aware 4D human motion generation (MSDI) on Mitsuba 3 / Dr.Jit.

``import mi_msdi`` does three things, in this order:

1. finds a libLLVM >= 16 for Dr.Jit's LLVM backend (see :mod:`mi_msdi._llvm`) before Dr.Jit
   initialises, or raises a clear :class:`~mi_msdi._llvm.LLVMNotFoundError`;
2. selects a Mitsuba variant: ``llvm_ad_rgb`` by default, ``cuda_ad_rgb`` when
   ``MI_MSDI_VARIANT=cuda_ad_rgb`` is set and a GPU is present, or any variant already chosen
   with ``mi.set_variant`` before the import if it is an ``*_ad_*`` variant;
3. registers the plugins in :mod:`mi_msdi.plugins` (``gaussian_human`` shape,
   ``gaussian_rf`` integrator) for that variant.

Use :func:`set_variant` (not ``mi.set_variant``) to switch later: Mitsuba keeps Python plugins
per variant, so they are registered again.
"""

from __future__ import annotations

import os

from ._llvm import LLVMNotFoundError, ensure_llvm

__version__ = "0.1.0"
DEFAULT_VARIANT = "llvm_ad_rgb"

ensure_llvm()

import drjit as dr  # noqa: E402  (must come after ensure_llvm)
import mitsuba as mi  # noqa: E402


def _check_backend(variant: str) -> None:
    if variant.startswith("llvm") and not dr.has_backend(dr.JitBackend.LLVM):
        raise LLVMNotFoundError(
            "Dr.Jit's LLVM backend is unavailable (no libLLVM >= 16 found); install it with "
            "`apt-get install libllvm19` or set DRJIT_LIBLLVM_PATH to a libLLVM.so >= 16.")
    if variant.startswith("cuda") and not dr.has_backend(dr.JitBackend.CUDA):
        raise RuntimeError(f"variant {variant!r} needs a CUDA GPU and driver; none was found. "
                           f"Unset MI_MSDI_VARIANT to use {DEFAULT_VARIANT}.")


def set_variant(variant: str | None = None) -> str:
    """Select a Mitsuba variant (default: ``$MI_MSDI_VARIANT`` or ``llvm_ad_rgb``) and register
    mi_msdi's plugins for it. Returns the variant name."""
    variant = variant or os.environ.get("MI_MSDI_VARIANT") or DEFAULT_VARIANT
    if variant not in mi.variants():
        raise ValueError(f"unknown Mitsuba variant {variant!r}; choose one of {mi.variants()}")
    if "_ad_" not in variant:
        raise ValueError(f"variant {variant!r} is not differentiable; mi_msdi needs an '*_ad_*' variant "
                         f"such as {DEFAULT_VARIANT}")
    _check_backend(variant)
    mi.set_variant(variant)
    from . import plugins

    plugins.register()
    return variant


def _initial_variant() -> str | None:
    current = mi.variant()
    if current and "_ad_" in current and not os.environ.get("MI_MSDI_VARIANT"):
        return current
    return None


set_variant(_initial_variant())

__all__ = ["LLVMNotFoundError", "set_variant", "DEFAULT_VARIANT", "__version__"]
