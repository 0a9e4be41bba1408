"""The plugins' look-dev parameters as ``mi.traverse`` shows them (docs/REFERENCE.md lists
them and which differentiate).

Every traversed value lives in device memory (``opaque``), never as a literal of a kernel:
``params[key] = v; params.update()`` then changes data, and the next render reuses the
compiled kernels. A parameter is either differentiable (``mi.ParamFlags.Differentiable``:
its gradient tested against central finite differences) or put with
``NonDifferentiable`` and refused, in one line, when it reaches ``parameters_changed`` with
gradient tracking enabled (``refuse_grad``) rather than giving a zero or wrong gradient.
Gradients need Dr.Jit >= 1.5 (Mitsuba 3.9.1): Dr.Jit 1.4's reverse mode fails inside the walks
("jitc_var_gather_packet(): vector size of 1 is not supported"), so there a differentiable
parameter refuses too (``check_grad``), saying so.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

DIFF = mi.ParamFlags.Differentiable
NONDIFF = mi.ParamFlags.NonDifferentiable


class NotDifferentiableError(ValueError):
    """Gradient tracking enabled on a parameter that has no derivative here (one line)."""


def opaque(value):
    """``value`` (a Dr.Jit array or struct) evaluated into device memory, in place."""
    dr.make_opaque(value)
    return value


def host(value) -> list[float]:
    """The float values of a (possibly grad-enabled) device array, read back."""
    return [float(x) for x in np.ravel(np.array(dr.detach(value), np.float64))]


GRADIENT_DRJIT = (1, 5)


def drjit_version() -> tuple[int, ...]:
    return tuple(int(x) for x in dr.__version__.split(".")[:2] if x.isdigit())


def check_grad(plugin: str, name: str, value) -> None:
    """``NotDifferentiableError`` if a differentiable parameter tracks gradients on a Dr.Jit
    older than ``GRADIENT_DRJIT``."""
    if dr.grad_enabled(value) and drjit_version() < GRADIENT_DRJIT:
        raise NotDifferentiableError(
            f"{plugin}: parameter {name!r}: gradients need Dr.Jit >= 1.5 (Mitsuba 3.9.1); "
            f"Dr.Jit {dr.__version__}'s reverse mode fails inside the walks")


def refuse_grad(plugin: str, name: str, value, why: str) -> None:
    """``NotDifferentiableError`` if ``value`` tracks gradients."""
    if dr.grad_enabled(value):
        raise NotDifferentiableError(f"{plugin}: parameter {name!r} is not differentiable "
                                     f"({why}); disable its gradient (dr.disable_grad) or "
                                     "differentiate another parameter")
