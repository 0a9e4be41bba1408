"""The packaged example scenes by name: what ``shellnoise reference grass`` and
``shellnoise scenes`` use, so that the examples work from an installed wheel as well as from a
checkout.

A scene argument names a file first: a path that exists (relative to the working folder, or
absolute) always wins. Otherwise a bare name (``grass``) or a bare ``name.toml`` is looked up
among the packaged scenes (``mi_shellnoise/scenes/NAME.toml``, package data; in a checkout
``validation/scenes/`` links to that folder). Anything else is not found: one line that lists
the packaged names.
"""
from __future__ import annotations

import os
import tomllib

from .scene import SceneError, example_scene

SUFFIX = ".toml"


def scenes_dir() -> str:
    """The folder of the packaged scenes."""
    return os.path.dirname(example_scene("fur_bunny"))


def packaged() -> dict[str, str]:
    """name -> path of every packaged scene, sorted by name."""
    d = scenes_dir()
    names = sorted(f[: -len(SUFFIX)] for f in os.listdir(d) if f.endswith(SUFFIX))
    return {n: os.path.join(d, n + SUFFIX) for n in names}


def description(path: str) -> str:
    """The one-line ``[scene].description`` of a scene file ('' if it has none)."""
    try:
        with open(path, "rb") as fh:
            raw = tomllib.load(fh)
    except (OSError, tomllib.TOMLDecodeError):
        return ""
    text = raw.get("scene", {}).get("description", "")
    return " ".join(str(text).split())


def resolve(arg: str) -> str:
    """The scene file a command-line scene argument names (module doc): the path itself
    where it exists, else the packaged scene of that name; ``SceneError`` (one line, the
    packaged names listed) where neither exists."""
    arg = os.fspath(arg)
    if os.path.lexists(arg):
        return arg
    name = arg[: -len(SUFFIX)] if arg.endswith(SUFFIX) else arg
    found = packaged()
    if os.path.basename(name) == name and name in found:
        return found[name]
    raise SceneError(f"{arg}: scene file not found, and no packaged scene has that name "
                     f"(packaged: {', '.join(found)}; 'shellnoise scenes' describes them)")
