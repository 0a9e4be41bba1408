"""The optional parts of the package and the extra that installs each (pyproject.toml
[project.optional-dependencies]): ``pip install shellnoise`` is the numpy model, the scene
files and the Mitsuba plugins; the rest is opt-in. A missing module is reported as one line
naming its extra (``missing``), never a traceback."""
from __future__ import annotations

# top-level module -> the extra that installs it
EXTRA_OF = {"moderngl": "realtime", "moderngl_window": "viewer", "imgui_bundle": "viewer",
            "tomlkit": "viewer", "matplotlib": "validate", "skimage": "validate",
            "flip_evaluator": "validate", "colour": "validate", "adjustText": "validate",
            "ray": "farm"}


def extra_of(error: ImportError) -> str | None:
    """The extra whose module ``error`` lacks, or None (not one of ours)."""
    name = (getattr(error, "name", None) or "").split(".")[0]
    return EXTRA_OF.get(name)


def missing(what: str, error: ImportError) -> str:
    """One line: ``what`` needs the extra that installs the module ``error`` lacks."""
    extra = extra_of(error)
    module = (getattr(error, "name", None) or str(error)).split(".")[0]
    if extra is None:
        return f"{what}: not available in this build (no module {module!r})"
    return (f"{what} needs the '{extra}' extra (no module {module!r}): pip install "
            f"shellnoise[{extra}]")
