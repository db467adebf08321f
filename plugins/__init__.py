"""Mitsuba plugins of mi_msdi, installed as ``mi_msdi.plugins`` (one plugin per file).

- ``gaussian_rf`` (:mod:`.gaussian_rf`): Gaussian radiance-field integrator with lit surfaces.
- ``gaussian_lit`` (:mod:`.gaussian_lit`): lit Gaussians (albedo, shadows) for final renders.
- ``gaussian_human`` (:mod:`.gaussian_human`): a 3D-Gaussian human posed by a body + motion.

``import mi_msdi`` registers them for the selected variant. Mitsuba keeps Python plugins per
variant and builds their base classes from the variant's types, so :func:`register` re-executes
the plugin modules whenever the variant changed since their last import.
"""

from __future__ import annotations

import importlib
import sys

_MODULES = ("gaussian_rf", "gaussian_lit", "gaussian_human")  # gaussian_lit builds on gaussian_rf
_registered_for: set[str] = set()


def register() -> None:
    """Register every plugin for the current Mitsuba variant (idempotent per variant)."""
    import mitsuba as mi

    variant = mi.variant()
    if variant in _registered_for:
        return
    for name in _MODULES:
        full = f"{__name__}.{name}"
        if full in sys.modules:
            importlib.reload(sys.modules[full])  # rebuild classes for this variant; registers
        else:
            importlib.import_module(full)  # registers at the bottom of the module
    _registered_for.add(variant)
