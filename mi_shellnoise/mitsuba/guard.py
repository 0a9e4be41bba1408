"""A warning where an integrator that is not this package's would drop a ``shellnoise``
object without a word.

A ``shellnoise`` object at the top level of a scene is traced by ``shellnoise_path``, which
finds it by traversing the scene. Every other integrator (Mitsuba's ``path``, ``volpath``,
``prb``, ``direct``, a user's own) ignores top-level children that are not shapes, emitters
or sensors: the noise vanishes from the image. Mitsuba calls no method of a child object per
render, so ``install()`` wraps ``render`` where Mitsuba defines it for the current variant:
``mi.Integrator.render`` (every C++ integrator, and Python ones that do not override it; both
``mi.render(scene)`` and a direct ``integrator.render(scene, ...)`` go through it) and the
``render`` of Mitsuba's Python integrators (``ADIntegrator``: ``prb``, ``prbvolpath``, ...).
Before the render the wrapper looks for top-level ``shellnoise`` children; where there are
some and the integrator is not one of this package's, it logs one Mitsuba warning (``mi.Log``,
level Warn) per render naming ``shellnoise_path``, then renders as asked. A ``shellnoise``
medium given as the interior of a shape (how ``volpath`` renders it, ``render.medium_box``) is
not a top-level child: no warning.
"""
from __future__ import annotations

import functools
import sys

import mitsuba as mi

MARK = "_shellnoise_guard"
AD_MODULES = "mitsuba.python.ad.integrators."


def top_level_noises(scene) -> list[str]:
    """Names of the scene's top-level ``shellnoise`` children."""
    from .medium import ShellNoiseMedium

    class Collect(mi.TraversalCallback):
        def __init__(self):
            mi.TraversalCallback.__init__(self)
            self.names = []

        def put(self, name, value, flags, cpptype=None):
            if isinstance(value, ShellNoiseMedium) and name not in self.names:
                self.names.append(name)

    cb = Collect()
    scene.traverse(cb)
    return cb.names


def ignored_message(integrator, names) -> str:
    what = str(integrator).split("[", 1)[0].strip() or type(integrator).__name__
    return (f"shellnoise: {what} ignores the shellnoise object(s) {', '.join(names)} of this "
            "scene, which render as if absent; use the 'shellnoise_path' integrator, which "
            "traces them with the scene's surfaces, BSDFs and emitters")


def check(integrator, scene) -> str | None:
    """The warning for rendering ``scene`` with ``integrator`` (None: nothing is dropped)."""
    if type(integrator).__module__.startswith("mi_shellnoise.") or not isinstance(
            scene, mi.Scene):
        return None
    names = top_level_noises(scene)
    return ignored_message(integrator, names) if names else None


def _wrap(render):
    @functools.wraps(render)
    def guarded(self, *args, **kwargs):
        msg = check(self, kwargs["scene"] if "scene" in kwargs else (args[0] if args else None))
        if msg:
            mi.Log(mi.LogLevel.Warn, msg)
        return render(self, *args, **kwargs)
    setattr(guarded, MARK, True)
    return guarded


def targets() -> list[type]:
    """The classes of the current variant that define ``render``: ``mi.Integrator`` and
    Mitsuba's Python integrators."""
    out = [mi.Integrator]
    for name, mod in list(sys.modules.items()):
        if name.startswith(AD_MODULES) and mod is not None:
            out += [c for c in vars(mod).values() if isinstance(c, type)
                    and issubclass(c, mi.Integrator) and "render" in c.__dict__]
    return out


def install() -> None:
    """Wrap ``render`` of every target once (idempotent; per variant: each has its classes)."""
    for cls in targets():
        render = cls.__dict__["render"]
        if not getattr(render, MARK, False):
            setattr(cls, "render", _wrap(render))
