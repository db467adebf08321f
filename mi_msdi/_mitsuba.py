"""Dr.Jit and Mitsuba, set up for mi_msdi's rendering code.

Importing this module, which the rendering layer (:mod:`mi_msdi.render`) does and
:func:`mi_msdi.init` does for users, does three things, once and in this order:

1. finds a libLLVM >= 16 for Dr.Jit's LLVM backend (:mod:`mi_msdi._llvm`) before Dr.Jit loads, or
   raises a clear :class:`~mi_msdi._llvm.LLVMNotFoundError`;
2. selects a Mitsuba variant: ``llvm_ad_rgb`` by default, ``cuda_ad_rgb`` when
   ``MI_MSDI_VARIANT=cuda_ad_rgb`` is set and a GPU is present, or any variant already chosen with
   ``mi.set_variant`` before if it is an ``*_ad_*`` variant;
3. registers mi_msdi's Mitsuba plugins (``gaussian_human``, ``gaussian_rf``, ``gaussian_lit``) for
   it, loading :mod:`mi_msdi.plugins` by name as Mitsuba loads its own.

Nothing else in mi_msdi imports Dr.Jit or Mitsuba: bodies, planning, the prior, the optimiser and
the metrics import and run without libLLVM.
"""

from __future__ import annotations

import importlib
import os

from ._llvm import LLVMNotFoundError, ensure_llvm

ensure_llvm()

import drjit as dr  # noqa: E402  (after ensure_llvm)
import mitsuba as mi  # noqa: E402
from .errors import UserError

DEFAULT_VARIANT = "llvm_ad_rgb"


def _check_backend(variant: str) -> None:
    if variant.startswith("llvm") and not dr.has_backend(dr.JitBackend.LLVM):
        raise LLVMNotFoundError(
            "Dr.Jit's LLVM backend is unavailable (no libLLVM >= 16 found); install it with "
            "`apt-get install libllvm19` or set DRJIT_LIBLLVM_PATH to a libLLVM.so >= 16."
        )
    if variant.startswith("cuda") and not dr.has_backend(dr.JitBackend.CUDA):
        raise RuntimeError(
            f"variant {variant!r} needs a CUDA GPU and driver; none was found. "
            f"Unset MI_MSDI_VARIANT to use {DEFAULT_VARIANT}."
        )


def set_variant(variant: str | None = None) -> str:
    """Select a Mitsuba variant (default: ``$MI_MSDI_VARIANT`` or ``llvm_ad_rgb``) and register
    mi_msdi's plugins for it. Returns the variant name."""
    variant = variant or os.environ.get("MI_MSDI_VARIANT") or DEFAULT_VARIANT
    if variant not in mi.variants():
        raise UserError(f"unknown Mitsuba variant {variant!r}; choose one of {mi.variants()}")
    if "_ad_" not in variant:
        raise UserError(
            f"variant {variant!r} is not differentiable; mi_msdi needs an '*_ad_*' variant such as {DEFAULT_VARIANT}"
        )
    _check_backend(variant)
    mi.set_variant(variant)
    importlib.import_module(f"{__package__}.plugins").register()
    return variant


def _initial_variant() -> str | None:
    current = mi.variant()
    if current and "_ad_" in current and not os.environ.get("MI_MSDI_VARIANT"):
        return current
    return None


set_variant(_initial_variant())
