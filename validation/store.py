"""Each finished case of a run, kept on disk: ``OUT/cases/<case>/``, written whole or not at all.

A case folder holds ``case.json`` (every number of the case: its sweep table, timings, counted
work, reference, fronts; no images), the settings it ran with and their hash, and the case's
pictures: ``reference.exr``/``.png``, each method's lowest-FLIP image (EXR and PNG) with its
FLIP and colour-difference maps, the image grid ``grid.png`` and the case's own error-vs-time
plot ``plot.png``. It is written under a temporary name in ``OUT/cases/`` and renamed into
place when complete, so a folder under its case's name is always whole: a run stopped at any
moment leaves the cases it finished, and ``--resume`` takes a folder whose hash equals the
one this run computes for the case (same scene content, view, settings, knob grids, reference
renderer, the code its numbers come from (``code_hash``) and the device) instead of rendering
the case again.

Folder names: the case name with ``/`` as ``_`` (``grass/far`` -> ``grass_far``); the
hard-case suite is ``hardcases``.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import socket
import tempfile
from pathlib import Path

from mi_shellnoise.files import write_text

CASES = "cases"
HARDCASES = "hardcases"


def slug(name: str) -> str:
    return name.replace("/", "_")


def folder(out, name: str) -> Path:
    return Path(out) / CASES / slug(name)


# the code a case's numbers come from (not the report's): its hash is part of the settings
CODE = ("mi_shellnoise/**/*.py", "realtime/**/*.py", "realtime/shaders/*",
        *(f"validation/{m}.py" for m in ("cases", "images", "knobs", "methods", "metrics",
                                         "pareto", "refcache", "sweep", "timing")))


def code_hash() -> str:
    """sha256 of the files the numbers of a case come from (``CODE``): an edit there makes a
    stored case stale for ``--resume``; a change of the report's code or the docs does not."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for f in sorted({q for pat in CODE for q in root.glob(pat) if q.is_file()}):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:24]


def settings_hash(settings: dict) -> str:
    """sha256 of a case's settings (JSON, keys sorted): what ``--resume`` compares."""
    text = json.dumps(settings, sort_keys=True, default=str, allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def case_settings(case, grid: dict, cfg: dict, reference: str, run: dict) -> dict:
    """What a case's results depend on, besides the code of the renderers: the scene file's
    content, the view, the suite and scene settings, the knob grids, the reference renderer,
    and the run's code hash and device (``run``)."""
    sc = getattr(case, "_scene", None)
    cam = case.camera
    return {"case": case.name, "scene": sc.content_hash() if sc is not None else None,
            "camera": [list(map(float, cam.origin)), list(map(float, cam.target)),
                       list(map(float, cam.up)), float(cam.fov_y_deg), list(cam.resolution)],
            "background": list(map(float, case.background)), "lit": bool(case.lit),
            "drop": list(case.drop),
            "settings": {k: v for k, v in {**cfg, **case.settings}.items()
                         if not k.startswith("_")},
            "methods": grid, "reference": reference, **run}


def write_case(out, res: dict, settings: dict, pictures) -> Path:
    """Write one case's folder whole: ``pictures(folder) -> {name: file}`` draws its images
    into the temporary folder; ``case.json`` gets the stripped results (``sweep.strip_images``)
    with ``files`` (paths relative to ``out``) and the settings with their hash."""
    from .sweep import dumps
    final = folder(out, res["name"])
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.{_tag()}", dir=final.parent))
    try:
        files = (pictures(tmp) if pictures else None) or {}
        rel = {k: f"{CASES}/{final.name}/{v}" for k, v in files.items()}
        data = dict(res, files=rel, settings=settings, settings_hash=settings_hash(settings))
        write_text(tmp / "case.json", dumps(data))
        os.chmod(tmp, 0o777 & ~_umask())
        _replace_dir(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    res["files"] = rel
    return final


def _tag() -> str:
    """``host-pid.``: whose temporary folder it is (``clean_stale``)."""
    host = "".join(c if c.isalnum() else "_" for c in socket.gethostname()) or "host"
    return f"{host}-{os.getpid()}."


def clean_stale(out) -> list[str]:
    """Remove the temporary case folders in ``out/cases`` left by processes of this host that
    are gone (a run killed while it wrote a case); returns what was removed."""
    d = Path(out) / CASES
    host = _tag().split("-")[0]
    removed = []
    for e in d.glob(".*"):
        parts = e.name[1:].split(".")
        tag = next((q for q in parts if q.startswith(host + "-")), None)
        pid = tag[len(host) + 1:] if tag else ""
        if not (e.is_dir() and pid.isdigit()) or int(pid) == os.getpid() or _alive(int(pid)):
            continue
        shutil.rmtree(e, ignore_errors=True)
        removed.append(str(e))
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True
    return True


def _umask() -> int:
    from mi_shellnoise.files import umask
    return umask()


def _replace_dir(tmp: Path, final: Path) -> None:
    """Put the folder ``tmp`` at ``final`` (``files.publish_dir``: an old folder there is
    renamed away first and removed after; a reader sees the old case, none, or the new one)."""
    from mi_shellnoise.files import publish_dir
    old = final.parent / f".{final.name}.{_tag()}old"
    publish_dir(tmp, final, old)


def load_case(out, name: str) -> dict | None:
    """The stored case ``name`` (its ``case.json``), or None when there is none or it cannot
    be read."""
    try:
        return json.loads((folder(out, name) / "case.json").read_text())
    except (OSError, ValueError):
        return None


def complete(out, name: str, settings: dict) -> dict | None:
    """The stored case when it ran with exactly these settings (``--resume``), else None."""
    data = load_case(out, name)
    if data is None or data.get("settings_hash") != settings_hash(settings):
        return None
    return data
