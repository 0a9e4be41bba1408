"""shellnoise: volumetric shell spot noise (Pavie et al. 2016).

``mi_shellnoise.model`` is the specification (numpy, float64). Importing this package picks no
Mitsuba variant: it only points Dr.Jit at a usable libLLVM (see ``llvm``). Mitsuba plugins are
registered for the variant the user has set, by ``mi_shellnoise.register()`` (also done on import
when a variant is already set).
"""
from . import llvm as _llvm

_llvm.configure()

__version__ = "0.1.0"


def register():
    """Register the Mitsuba plugins for the current variant (``mi.set_variant`` first)."""
    from .mitsuba import register as _register   # noqa: WPS433 (lazy: mitsuba is heavy)
    return _register()


def _register_if_variant():
    import sys
    mi = sys.modules.get("mitsuba")
    if mi is None:
        return
    try:
        if mi.variant() is None:
            return
    except Exception:  # pragma: no cover - mitsuba without a variant API
        return
    try:
        register()
    except ImportError:
        pass


_register_if_variant()
