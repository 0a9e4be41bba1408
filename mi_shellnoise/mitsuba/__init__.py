"""Mitsuba 3 plugins of shell spot noise (issue 3). ``register()`` registers them for the
current variant; importing this package never calls ``mi.set_variant``."""
from __future__ import annotations


class FlatKernelError(ValueError):
    """A flat (sheet) kernel given to something that needs point densities (the medium)."""


def register():
    """Register every plugin type of this package for the current Mitsuba variant."""
    import mitsuba as mi
    if mi.variant() is None:
        raise RuntimeError("call mi.set_variant(...) before registering the shellnoise plugins")
    from . import ea_integrator, lit_integrator, medium
    ea_integrator.register()
    lit_integrator.register()
    medium.register()
