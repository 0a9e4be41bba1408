"""Mitsuba 3 plugins of shell spot noise and the reference renderer built on them.

Importing this package points Dr.Jit at a libLLVM >= 16 (``llvm.configure``: Dr.Jit 1.5 with
LLVM 15 aborts the process on the first ``dr.minimum``) and never calls ``mi.set_variant``.
``register()`` registers the plugins for the current variant; it runs on import when Mitsuba
is already imported with a variant set.
"""
from __future__ import annotations

from . import llvm as _llvm

_llvm.configure()


class FlatKernelError(ValueError):
    """A flat (sheet) kernel given to something that needs point densities (the medium)."""


def register():
    """Register every plugin type of this package for the current Mitsuba variant."""
    import mitsuba as mi
    if mi.variant() is None:
        raise RuntimeError("call mi.set_variant(...) before registering the shellnoise plugins")
    from . import ea_integrator, lit_integrator, medium, path_integrator
    ea_integrator.register()
    lit_integrator.register()
    medium.register()
    path_integrator.register()


def _register_if_variant():
    import sys
    mi = sys.modules.get("mitsuba")
    if mi is None or mi.variant() is None:
        return
    register()


_register_if_variant()
