"""What a command's options set for all of its work, in one frozen object passed with the work:
the folders a scene may read beyond its own (``--allow-path``) and the memory budget
(``--max-memory``).

- ``Settings`` is given to the loaders (``scene.load(path, settings)``; a loaded ``Scene``
  keeps the settings it was loaded with, so everything it reads later obeys them) and travels
  with every farm task (``farm.Farm.map`` runs each task under the driver's settings on the
  worker): nothing of it lives in a module global of the driver.
- ``use(s)``: run a block under ``s`` (the command line runs each command so, a farm task its
  own work); ``current()``: the settings of the block that runs, else the process default.
- The process default is what a Python user changes with ``mi_shellnoise.settings.allow(DIRS)``
  (and ``resources.set_budget``); inside ``use`` those change the block's settings instead.

This module imports nothing of the project: every layer may read it.
"""
from __future__ import annotations

import contextlib
import contextvars
import os
from dataclasses import dataclass, replace


class SettingsError(ValueError):
    """An option out of its range: one line naming it."""


@dataclass(frozen=True)
class Settings:
    """``allow_paths``: real paths of folders scenes may read beyond their own folder and the
    packaged data; ``max_memory``: the memory budget in bytes (None: what the process may
    still use, ``resources.budget``)."""

    allow_paths: tuple = ()
    max_memory: int | None = None

    def allowing(self, dirs) -> "Settings":
        """These settings with ``dirs`` allowed too (each must be a folder)."""
        out = list(self.allow_paths)
        for d in dirs or ():
            r = os.path.realpath(os.fspath(d))
            if not os.path.isdir(r):
                raise SettingsError(f"--allow-path {d}: not a folder")
            if r not in out:
                out.append(r)
        return replace(self, allow_paths=tuple(out))

    def with_budget(self, max_memory: int | None) -> "Settings":
        if max_memory is not None and not int(max_memory) > 0:
            raise SettingsError(f"--max-memory: expected a positive size, got {max_memory}")
        return replace(self, max_memory=None if max_memory is None else int(max_memory))


_default = Settings()
_current: contextvars.ContextVar = contextvars.ContextVar("shellnoise_settings", default=None)


def current() -> Settings:
    """The settings of the running command or task (``use``), else the process default."""
    s = _current.get()
    return _default if s is None else s


@contextlib.contextmanager
def use(s: Settings):
    """Run the block under ``s``."""
    if not isinstance(s, Settings):
        raise TypeError(f"expected a Settings, got {type(s).__name__}")
    token = _current.set(s)
    try:
        yield s
    finally:
        _current.reset(token)


def update(**changes) -> Settings:
    """Replace fields of the current settings: those of the running block inside ``use``,
    else the process default (the Python API's ``allow``, ``resources.set_budget``)."""
    global _default
    new = replace(current(), **changes)
    if _current.get() is None:
        _default = new
    else:
        _current.set(new)
    return new


def reset_default() -> None:
    """The process default back to no allowed folder and the automatic budget."""
    global _default
    _default = Settings()


def allow(dirs) -> None:
    """Allow scenes to read files under ``dirs`` too (``--allow-path``); cumulative. Changes
    the settings of the running command (``use``), else the process default: what scenes
    loaded afterwards without explicit settings obey."""
    update(allow_paths=current().allowing(dirs).allow_paths)


def reset_allowed() -> None:
    """No folder allowed beyond a scene's own (in the current settings)."""
    update(allow_paths=())
