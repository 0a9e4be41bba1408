"""Mitsuba 3 plugins of shell spot noise and the reference renderer built on them.

Importing this package points Dr.Jit at a libLLVM >= 16 (``llvm.configure``: Dr.Jit 1.5 with
LLVM 15 aborts the process on the first ``dr.minimum``) and never calls ``mi.set_variant``.
``register()`` registers the plugins for the current variant; it runs on import when Mitsuba
is already imported with a variant set, and again whenever ``mi.set_variant`` changes it
(a Mitsuba variant callback), so ``mi.set_variant(...)`` before or after the import both work.

Variants: the plugins run on ``SUPPORTED_VARIANTS``: ``llvm_ad_rgb`` (tested) and
``cuda_ad_rgb`` (the same Dr.Jit code on the CUDA backend; it needs a CUDA device, and none
was available to test it). Scalar variants (the plugins are vectorized Dr.Jit loops),
spectral, mono and polarized ones (the noise carries RGB colours) are refused with one line
that names the supported ones (``VariantError``): by ``register()``, by the import under such
a variant, and, after a switch to one, by loading any shellnoise plugin. One process runs the
plugins on one variant: their classes derive from that variant's Mitsuba classes.
"""
from __future__ import annotations

from . import llvm as _llvm
from .errors import FlatKernelError  # noqa: F401  (mi_shellnoise.mitsuba.FlatKernelError)

_llvm.configure()

SUPPORTED_VARIANTS = ("llvm_ad_rgb", "cuda_ad_rgb")
PLUGINS = {"shellnoise_ea": "integrator", "shellnoise_lit": "integrator",
           "shellnoise_path": "integrator", "shellnoise": "medium"}


def set_threads(n: int) -> None:
    """Dr.Jit's thread count in this process (a farm worker: the CPUs its task was given, so
    that the workers of one machine do not oversubscribe it); 0: left as it is. Images do not
    depend on it (tested)."""
    if not n:
        return
    import drjit as dr
    if dr.thread_count() != int(n):
        dr.set_thread_count(int(n))


class VariantError(RuntimeError):
    """A Mitsuba variant the plugins do not run on (one line naming the ones they run on)."""


def unsupported(variant: str) -> str:
    return (f"shellnoise: Mitsuba variant {variant!r} is not supported; the shellnoise plugins "
            f"run on {' and '.join(SUPPORTED_VARIANTS)} (cuda_ad_rgb needs a CUDA device): "
            "call mi.set_variant('llvm_ad_rgb')")


def register():
    """Register every plugin type of this package for the current Mitsuba variant (and the
    warning of ``guard``); ``VariantError`` for a variant they do not run on."""
    import mitsuba as mi
    variant = mi.variant()
    if variant is None:
        raise RuntimeError("call mi.set_variant('llvm_ad_rgb') before registering the "
                           "shellnoise plugins")
    if variant not in SUPPORTED_VARIANTS:
        raise VariantError(unsupported(variant))
    from . import ea_integrator, guard, lit_integrator, medium, path_integrator
    if not issubclass(medium.ShellNoiseMedium, mi.Medium):
        raise VariantError(f"shellnoise: the plugins were loaded for another variant in this "
                           f"process ({medium.ShellNoiseMedium.__mro__[1].__module__}); one "
                           f"process runs them on one variant: start a new one for "
                           f"{variant}")
    ea_integrator.register()
    lit_integrator.register()
    medium.register()
    path_integrator.register()
    guard.install()


def _refuse_plugins(message: str) -> None:
    """Register every plugin name so that loading it raises ``VariantError(message)`` (Mitsuba
    then reports it) instead of an unknown-plugin error."""
    import mitsuba as mi

    def refuse(props):
        raise VariantError(message)
    for name, kind in PLUGINS.items():
        getattr(mi, f"register_{kind}")(name, refuse)


def _on_variant(old, new):
    """Mitsuba's variant callback: the plugins for the new variant, or refusals."""
    if new is None:
        return
    try:
        register()
    except VariantError as e:
        _refuse_plugins(str(e))


def _register_if_variant():
    import sys
    mi = sys.modules.get("mitsuba")
    if mi is not None and mi.variant() is not None:
        register()                # an unsupported variant: VariantError, the import fails


def _follow_variants():
    import mitsuba.detail
    add = getattr(mitsuba.detail, "add_variant_callback", None)
    if add is not None:
        add(_on_variant)


_register_if_variant()
_follow_variants()
