"""mi_msdi: zero-shot, object-aware 4D human motion generation (MSDI) on Mitsuba 3 / Dr.Jit.

``import mi_msdi`` loads nothing else: bodies, planning, the motion prior, the optimiser and the
metrics import and run without Dr.Jit, Mitsuba or libLLVM. Rendering sets them up on first use
(:mod:`mi_msdi._mitsuba`: libLLVM >= 16 found, a variant selected, the plugins registered); to load
scene XML that uses mi_msdi's plugins with plain Mitsuba, call :func:`init` first::

    import mi_msdi, mitsuba as mi
    mi_msdi.init()                       # llvm_ad_rgb (or $MI_MSDI_VARIANT), plugins registered
    scene = mi.load_file("scenes/human_table.xml")

Use :func:`set_variant` (not ``mi.set_variant``) to switch later: Mitsuba keeps Python plugins
per variant, so they are registered again.
"""

from __future__ import annotations

from ._llvm import LLVMNotFoundError

__version__ = "0.1.0"


def init() -> str:
    """Set up Dr.Jit and Mitsuba for mi_msdi (once; :mod:`mi_msdi._mitsuba`) and return the
    variant in use. Raises :class:`LLVMNotFoundError` without a libLLVM >= 16."""
    from . import _mitsuba

    return _mitsuba.mi.variant()


def set_variant(variant: str | None = None) -> str:
    """Select a Mitsuba variant (default: ``$MI_MSDI_VARIANT`` or ``llvm_ad_rgb``) and register
    mi_msdi's plugins for it. Returns the variant name."""
    from . import _mitsuba

    return _mitsuba.set_variant(variant)


__all__ = ["LLVMNotFoundError", "init", "set_variant", "__version__"]
