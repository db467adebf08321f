"""Mitsuba plugins of mi_msdi, installed as ``mi_msdi.plugins`` (one plugin per file).

- :mod:`.common`: what the Gaussian integrators share (exact hits and kernel).
- ``gaussian_rf`` (:mod:`.gaussian_rf`): Gaussian radiance-field integrator with lit surfaces.
- ``gaussian_lit`` (:mod:`.gaussian_lit`): lit Gaussians (albedo, shadows) for final renders.
- ``gaussian_human`` (:mod:`.gaussian_human`): a 3D-Gaussian human posed by a body + motion.

``import mi_msdi`` registers them for the selected variant; ``mi_msdi.set_variant`` registers
them again after a switch (their classes derive from the variant's types).
"""

from __future__ import annotations

import importlib
import sys

_MODULES = ("common", "gaussian_rf", "gaussian_lit", "gaussian_human")  # each builds on the ones before
_last_variant: list[str] = []  # the variant the plugin modules were last executed for


def register() -> None:
    """Register every plugin for the current Mitsuba variant. Re-executes the plugin modules
    whenever the variant differs from the last registration (the registry keeps only the most
    recent factory per name, and the classes are built from the variant's types)."""
    import mitsuba as mi

    variant = mi.variant()
    if _last_variant and _last_variant[0] == variant:
        return
    for name in _MODULES:
        full = f"{__name__}.{name}"
        if full in sys.modules:
            importlib.reload(sys.modules[full])  # rebuild classes for this variant; registers
        else:
            importlib.import_module(full)  # registers at the bottom of the module
    _last_variant[:] = [variant]
