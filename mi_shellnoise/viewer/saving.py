"""The viewer's document on disk: how a ``Document`` (``edits.py``) is saved, autosaved,
recovered and copied for a reference render. The editing itself is ``edits.py``'s.

``save`` writes painted arrays to new content-named ``.npy`` files next to the scene
(``<stem>.<field>.<hash>.npy``), then the TOML, each through ``mi_shellnoise.files`` (temporary
file + rename, atomic on POSIX): a crash at any point leaves the old scene file, and every file
it references, as they were. The text is parsed as a scene before it is written and the saved
file is read back through ``scene.load`` as a check. Unsaved edits are autosaved into a hidden
folder beside the scene (``.<name>.recovery``), never over the scene file.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import re
import shutil
import time

import numpy as np
import tomlkit

from .. import files, scene as scene_mod, settings as settings_mod
from ..camera import Camera
from ..scene import SceneError

PAINT_FILE = re.compile(r"^(?P<stem>.+)\.(?P<field>[a-z]+)\.(?P<hash>[0-9a-f]{12})\.npy$")


def clean(v):
    """Numbers as a person would type them: floats to 7 significant digits (the precision of
    the UI's float32 widgets), so that a saved file reads 0.1, not 0.10000000149011612."""
    if isinstance(v, bool) or v is None or isinstance(v, str):
        return v
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        f = float(v)
        if not math.isfinite(f):
            raise SceneError(f"expected a finite number, got {f}")
        return float(f"{f:.7g}")
    if isinstance(v, dict):
        return {k: clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [clean(x) for x in v]
    return v


def inline(d: dict):
    """A dict as a TOML inline table ({type = "wind", ...}): one line, as the example scenes."""
    t = tomlkit.inline_table()
    for k, v in d.items():
        t[k] = inline(v) if isinstance(v, dict) else v
    return t


def write_camera(table, cam: Camera):
    """A view into a ``[camera]`` table, numbers as typed."""
    table["origin"], table["target"], table["up"] = (clean(list(v)) for v in (
        cam.origin, cam.target, cam.up))
    table["fov_y"] = clean(cam.fov_y_deg)
    table["resolution"] = [int(cam.resolution[0]), int(cam.resolution[1])]
    return table


class DocumentFiles:
    """The file side of ``edits.Document`` (a mixin: the document's ``path``, ``toml``,
    ``paint``, ``scene`` and its ``end_stroke``, ``text``, ``_key``, ``_validate``, ``_table``)."""

    def paint_file(self, name: str, arr: np.ndarray) -> str:
        """Content-named sidecar of a painted field: ``<stem>.<field>.<hash>.npy``."""
        h = hashlib.sha256(np.ascontiguousarray(arr, np.float32).tobytes()).hexdigest()[:12]
        stem = os.path.splitext(os.path.basename(self.path))[0]
        return f"{stem}.{name}.{h}.npy"

    def save(self, path: str | None = None) -> str:
        """Write the scene (and its painted fields) atomically; returns the path written."""
        self.end_stroke()
        path = os.path.abspath(path or self.path)
        if os.path.dirname(path) != self.base_dir:
            self._rebase(os.path.dirname(path))
        self.path = path
        for name, arr in self.paint.items():
            fname = self.paint_file(name, arr)
            target = os.path.join(self.base_dir, fname)
            if not os.path.exists(target):          # content-named: same name, same data
                files.save_npy(target, np.asarray(arr, np.float32))
                self._written.add(fname)
            self._table("fields")[name] = inline({"type": "vertex", "file": fname})
        self.paint = {}
        text = self.text()
        scene_mod.loads(text, path)                  # never write what cannot be read back
        files.write_text(path, text)
        self.scene = scene_mod.load(path)            # read back from disk: the check
        self._saved = self._key()
        self.discard_recovery()
        return path

    # recovery ------------------------------------------------------------------
    @property
    def recovery_dir(self) -> str:
        return os.path.join(self.base_dir, f".{os.path.basename(self.path)}.recovery")

    def write_recovery(self):
        """Autosave of unsaved edits (text as is + painted arrays) in a hidden folder beside the
        scene; the scene file itself is untouched. ``recover`` reads it back after a crash."""
        d = self.recovery_dir
        os.makedirs(d, exist_ok=True)
        for name, arr in self.paint.items():
            files.save_npy(os.path.join(d, f"{name}.npy"), np.asarray(arr, np.float32))
        index = {"fields": sorted(self.paint), "time": time.time()}
        files.write_text(os.path.join(d, "index.json"), json.dumps(index))
        text = self.text()
        files.write_text(os.path.join(d, "scene.toml"), text)

    def discard_recovery(self):
        shutil.rmtree(self.recovery_dir, ignore_errors=True)

    @staticmethod
    def has_recovery(path: str) -> bool:
        """An autosave newer than the scene file (a session that ended without saving)."""
        path = os.path.abspath(path)
        r = os.path.join(os.path.dirname(path), f".{os.path.basename(path)}.recovery",
                         "scene.toml")
        try:
            return os.path.getmtime(r) >= os.path.getmtime(path)
        except OSError:
            return os.path.exists(r)

    @classmethod
    def recover(cls, path: str) -> DocumentFiles:
        """The document as it was autosaved (unsaved: ``dirty``), for the scene at ``path``."""
        path = os.path.abspath(path)
        d = os.path.join(os.path.dirname(path), f".{os.path.basename(path)}.recovery")
        with open(os.path.join(d, "scene.toml"), encoding="utf-8") as f:
            text = f.read()
        with open(os.path.join(d, "index.json"), encoding="utf-8") as f:
            index = json.load(f)
        doc = cls(path, text)
        doc.paint = {k: np.load(os.path.join(d, f"{k}.npy"), allow_pickle=False)
                     for k in index["fields"]}
        doc.scene = doc._validate()
        doc._saved = None                           # not what the scene file holds
        return doc

    def close(self):
        """Remove the painted-field files this session wrote that the saved scene does not use
        (kept until now because undo can go back to a state that references them)."""
        keep = self._sidecars(self.path)
        for f in self._written - keep:
            with contextlib.suppress(OSError):
                os.unlink(os.path.join(self.base_dir, f))
        self._written = set()

    def _sidecars(self, path) -> set:
        """Painted-field files (our naming pattern) the scene file at ``path`` references now."""
        try:
            raw = scene_mod.load(path).raw if os.path.exists(path) else {}
        except SceneError:
            return set()
        stem = os.path.splitext(os.path.basename(path))[0]
        out = set()
        for spec in raw.get("fields", {}).values():
            if isinstance(spec, dict) and spec.get("type") == "vertex":
                m = PAINT_FILE.match(str(spec.get("file", "")))
                if m and m["stem"] == stem:
                    out.add(spec["file"])
        return out

    def _rebase(self, new_dir: str):
        """Save-as into another folder: relative file references made to point at the same
        files. They now lie outside the scene's folder, so this session allows the old folder
        (``settings.allow``; other commands need ``--allow-path`` for it, or copy the files)."""
        settings_mod.allow([self.base_dir])
        for ref in _file_refs(self.toml):
            tbl, key = ref
            f = str(tbl[key])
            if f in ("bunny", "@bunny") or os.path.isabs(f):
                continue
            tbl[key] = os.path.relpath(os.path.join(self.base_dir, f), new_dir)

    def absolute_copy(self):
        """The scene text with every relative file made absolute (for a temporary copy)."""
        doc = tomlkit.parse(self.text())
        for tbl, key in _file_refs(doc):
            f = str(tbl[key])
            if f not in ("bunny", "@bunny") and not os.path.isabs(f):
                tbl[key] = os.path.join(self.base_dir, f)
        return doc

    def write_temporary(self, folder: str, camera: Camera | None = None,
                        time: float | None = None) -> str:
        """The current state (painted fields included) as a standalone scene file in
        ``folder``, optionally with ``camera`` as its view and ``time`` as the fields' clock
        (the wind the window shows): what ``Render reference`` runs."""
        doc = self.absolute_copy()
        if time is not None:
            if "render" not in doc:
                doc["render"] = tomlkit.table()
            doc["render"]["time"] = clean(time)
        fields = doc.get("fields")
        for name, arr in self.paint.items():
            f = os.path.join(folder, self.paint_file(name, arr))
            files.save_npy(f, np.asarray(arr, np.float32))
            if fields is None:
                doc["fields"] = fields = tomlkit.table()
            fields[name] = inline({"type": "vertex", "file": f})
        if camera is not None:
            doc["camera"] = write_camera(doc["camera"] if "camera" in doc else tomlkit.table(),
                                         camera)
        path = os.path.join(folder, os.path.basename(self.path))
        text = tomlkit.dumps(doc)
        scene_mod.loads(text, path)
        files.write_text(path, text)
        return path


def _file_refs(doc):
    """(table, key) of every file reference of a scene: mesh.file, fields.*.file,
    impulses.file, shell.profile.file."""
    out = []
    if "mesh" in doc and "file" in doc["mesh"]:
        out.append((doc["mesh"], "file"))
    if "impulses" in doc and "file" in doc["impulses"]:
        out.append((doc["impulses"], "file"))
    for spec in (doc.get("fields") or {}).values():
        if isinstance(spec, dict) and "file" in spec:
            out.append((spec, "file"))
    prof = (doc.get("shell") or {}).get("profile")
    if isinstance(prof, dict) and "file" in prof:
        out.append((prof, "file"))
    return out
