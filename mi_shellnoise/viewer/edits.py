"""The viewer's edit model: a scene file being edited, every UI action a method of ``Document``.

The document is the scene's TOML parsed by ``tomlkit`` (which keeps comments, key order and the
keys the viewer does not edit) plus the per-vertex arrays painted in this session (``paint``,
file-vertex order, kept in memory until saved). Every edit

  1. snapshots the state (TOML text + painted arrays) onto the undo stack,
  2. applies the change to the tomlkit document,
  3. validates the result the way every other command reads it (``scene.from_dict``, the
     kernel, and the cell-size rule of docs/MODEL.md s9 when the scale field is constant),
  4. rolls back and raises ``SceneError`` when it is invalid: the document never holds a scene
     the other commands would refuse.

``save`` writes painted arrays to new content-named ``.npy`` files next to the scene, then the
TOML through ``mi_shellnoise.files`` (temporary file + rename, atomic on POSIX): a crash at any point leaves
the old scene file, and every file it references, as they were. The saved file is read back
through ``scene.load`` as a check.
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

from .. import files, scene as scene_mod
from ..camera import Camera
from ..model import profile as profile_mod
from ..model.fields import FieldError
from ..model.kernel import MAX_GAUSSIANS
from ..model.shell import CellSizeError, check_cell_size, parse_fields
from ..scene import SceneError

UNDO_DEPTH = 200
SHELL_KEYS = tuple(sorted(scene_mod.SCHEMA["shell"] - {"kernel"}))    # the scene's schema
GAUSSIAN_KEYS = tuple(sorted(scene_mod.GAUSSIAN_KEYS))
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


def _inline(d: dict):
    """A dict as a TOML inline table ({type = "wind", ...}): one line, as the example scenes."""
    t = tomlkit.inline_table()
    for k, v in d.items():
        t[k] = _inline(v) if isinstance(v, dict) else v
    return t


class Document:
    """A scene being edited. ``path`` may be new (``Document.from_text``)."""

    def __init__(self, path: str, text: str | None = None):
        self.path = os.path.abspath(path)
        if text is None:
            try:
                with open(self.path, encoding="utf-8") as f:
                    text = f.read()
            except FileNotFoundError:
                raise SceneError(f"{path}: scene file not found") from None
        try:
            self.toml = tomlkit.parse(text)
        except tomlkit.exceptions.ParseError as e:
            raise SceneError(f"{path}: not valid TOML: {e}") from None
        self.paint: dict[str, np.ndarray] = {}     # field -> (V_file, comps) painted, unsaved
        self._undo: list = []
        self._redo: list = []
        self.last_label = ""
        self._written: set[str] = set()             # sidecar files this session wrote
        self._stroke = None                         # (field, state before, array) while painting
        self.merging, self._merge_label = False, None
        self.scene = self._validate()               # the file as loaded must itself be valid
        self._saved = self._key()
        self.version = 0                            # bumped by every change (the app rebuilds)

    # ------------------------------------------------------------------ state
    @property
    def base_dir(self) -> str:
        return os.path.dirname(self.path)

    def text(self) -> str:
        return tomlkit.dumps(self.toml)

    def raw(self) -> dict:
        """The scene as plain data, painted fields given by value (what ``from_dict`` reads)."""
        raw = self.toml.unwrap()
        paint = dict(self.paint)
        if self._stroke is not None:
            paint[self._stroke[0]] = self._stroke[2].copy()   # a new object per change
        for name, arr in paint.items():
            raw.setdefault("fields", {})[name] = {"type": "vertex", "values": arr}
        return raw

    def _state(self):
        return self.text(), dict(self.paint)

    def _restore(self, state):
        text, paint = state
        self.toml = tomlkit.parse(text)
        self.paint = dict(paint)
        self.scene = self._validate()
        self.version += 1

    def _key(self):
        h = hashlib.sha256(self.text().encode())
        for k in sorted(self.paint):
            h.update(k.encode())
            h.update(np.ascontiguousarray(self.paint[k]).tobytes())
        return h.hexdigest()

    @property
    def dirty(self) -> bool:
        """Unsaved changes (an edit then its undo is not a change)."""
        return self._key() != self._saved

    def _validate(self):
        sc = scene_mod.from_dict(self.raw(), self.path)
        if sc.mesh is not None:
            kern = sc.kernel()
            try:      # fields and profile parse (expressions, files, shapes) without the mesh
                parse_fields(sc.fields, None, sc.base_dir)
                profile_mod.make(sc.shell.get("profile"), sc.base_dir)
            except (FieldError, profile_mod.ProfileError) as e:
                raise SceneError(f"{self.path}: {e}") from None
            scale = sc.fields.get("scale", 1.0)
            if isinstance(scale, (int, float)) or (isinstance(scale, list) and all(
                    isinstance(s, (int, float)) for s in scale)):
                try:
                    check_cell_size(sc.params(), kern, float(np.max(scale)))
                except CellSizeError as e:
                    raise SceneError(f"{self.path}: {e}") from None
        return sc

    # ------------------------------------------------------------------ edits
    @contextlib.contextmanager
    def edit(self, label: str):
        """One undoable edit: rolled back (and ``SceneError`` raised) when the result is invalid.
        While ``merging`` (a slider being dragged), consecutive edits of the same label make
        one undo entry."""
        before = self._state()
        try:
            yield self.toml
            self.scene = self._validate()
        except Exception as e:
            self._restore(before)
            if isinstance(e, SceneError):
                raise
            raise SceneError(f"{self.path}: {label}: {e}") from e
        if self._state()[0] == before[0] and self.paint.keys() == before[1].keys() and all(
                self.paint[k] is before[1][k] for k in self.paint):
            return                                   # nothing changed: no undo entry
        if not (self.merging and self._merge_label == label and self._undo and
                self._undo[-1][0] == label):
            self._undo.append((label, before))
            del self._undo[:-UNDO_DEPTH]
        self._merge_label = label if self.merging else None
        self._redo.clear()
        self.last_label = label
        self.version += 1

    def end_merge(self):
        """The drag is over: the next edit starts a new undo entry."""
        self.merging, self._merge_label = False, None

    def undo(self) -> str | None:
        if not self._undo:
            return None
        self.end_merge()
        label, state = self._undo.pop()
        self._redo.append((label, self._state()))
        self._restore(state)
        return label

    def redo(self) -> str | None:
        if not self._redo:
            return None
        label, state = self._redo.pop()
        self._undo.append((label, self._state()))
        self._restore(state)
        return label

    @property
    def can_undo(self) -> bool:
        return bool(self._undo)

    @property
    def can_redo(self) -> bool:
        return bool(self._redo)

    def _table(self, name):
        if name not in self.toml:
            self.toml[name] = tomlkit.table()
        return self.toml[name]

    def set(self, table: str, key: str, value, label: str | None = None):
        """``[table] key = value`` (tables created when missing; comments on the line kept)."""
        with self.edit(label or f"{table}.{key}"):
            v = clean(value)
            self._table(table)[key] = _inline(v) if isinstance(v, dict) else v

    def set_shell(self, **kv):
        """Cell size, impulses per cell, seed, height offset [min, max], jitters, profile..."""
        bad = set(kv) - set(SHELL_KEYS)
        if bad:
            raise SceneError(f"{self.path}: shell: not editable here: {sorted(bad)}")
        with self.edit("shell " + ", ".join(kv)):
            t = self._table("shell")
            for k, v in kv.items():
                v = clean(v)
                t[k] = _inline(v) if isinstance(v, dict) else v

    def set_profile(self, spec):
        """``"uniform"`` or a profile table ({type = "spot", radius, softness} ...)."""
        self.set_shell(profile=spec)

    def set_field(self, name: str, spec):
        """A field as data: a constant, an expression, a wind table...; drops painted values."""
        with self.edit(f"fields.{name}"):
            self.paint.pop(name, None)
            v = clean(spec)
            self._table("fields")[name] = _inline(v) if isinstance(v, dict) else v

    def set_wind(self, **params):
        """Orientation = the wind function (model.fields.wind): the animated comb direction."""
        cur = self.raw().get("fields", {}).get("orientation")
        spec = dict(cur) if isinstance(cur, dict) and cur.get("type") == "wind" else {"type": "wind"}
        spec.update(params)
        self.set_field("orientation", spec)

    def set_light(self, index: int, **kv):
        """Keys of the ``index``-th ``[[light]]`` (e.g. a directional light's ``direction``)."""
        lights = self.toml.get("light")
        if lights is None or not 0 <= index < len(lights):
            raise SceneError(f"{self.path}: light[{index}]: no such [[light]]")
        with self.edit(f"light[{index}] " + ", ".join(kv)):
            for k, v in kv.items():
                lights[index][k] = clean(v)

    def set_camera(self, cam: Camera):
        """Write a view into ``[camera]`` (the view a reference or a headless render uses)."""
        with self.edit("camera"):
            t = self._table("camera")
            t["origin"], t["target"], t["up"] = (clean(list(v)) for v in (cam.origin, cam.target,
                                                                          cam.up))
            t["fov_y"] = clean(cam.fov_y_deg)
            t["resolution"] = [int(cam.resolution[0]), int(cam.resolution[1])]

    # kernel ------------------------------------------------------------------
    def _kernel(self):
        sh = self._table("shell")
        if "kernel" not in sh:
            sh["kernel"] = tomlkit.aot()
        return sh["kernel"]

    @property
    def gaussians(self) -> list[dict]:
        return [dict(g) for g in self.raw().get("shell", {}).get("kernel", [])]

    def add_gaussian(self, like: int | None = None, **kv) -> int:
        """Append a Gaussian (a copy of ``like``, or a small round one); returns its index."""
        k = self.gaussians
        if len(k) >= MAX_GAUSSIANS:
            raise SceneError(f"{self.path}: shell.kernel: at most {MAX_GAUSSIANS} Gaussians")
        g = dict(k[like]) if like is not None else {"offset": [0.0, 0.0, 0.0],
                                                     "scales": [0.005, 0.005, 0.005],
                                                     "mass": 1e-4, "colour": [0.8, 0.8, 0.8]}
        g.update(kv)
        with self.edit("add gaussian"):
            t = tomlkit.table()
            for key, v in clean(g).items():
                t[key] = v
            self._kernel().append(t)
        return len(k)

    def remove_gaussian(self, i: int):
        with self.edit(f"remove gaussian {i}"):
            aot = self._kernel()
            if not 0 <= i < len(aot):
                raise SceneError(f"{self.path}: shell.kernel[{i}]: no such Gaussian")
            del aot[i]

    def set_gaussian(self, i: int, **kv):
        """Offset (move), rotation (Euler XYZ degrees), scales, mass, colour of Gaussian i."""
        bad = set(kv) - set(GAUSSIAN_KEYS)
        if bad:
            raise SceneError(f"{self.path}: shell.kernel[{i}]: unknown key(s) {sorted(bad)}")
        with self.edit(f"gaussian {i}: " + ", ".join(kv)):
            aot = self._kernel()
            if not 0 <= i < len(aot):
                raise SceneError(f"{self.path}: shell.kernel[{i}]: no such Gaussian")
            for k, v in kv.items():
                aot[i][k] = clean(v)

    def move_gaussian(self, i: int, offset):
        self.set_gaussian(i, offset=list(offset))

    # painting ------------------------------------------------------------------
    def begin_stroke(self, name: str, initial) -> np.ndarray:
        """Start one undoable paint stroke on field ``name``; returns the private float32
        (V_file, comps) array to paint into (the painted values, or ``initial()`` the first
        time). The live scene (``raw``) shows it while the stroke lasts."""
        if self._stroke is not None:
            self.end_stroke()
        cur = self.paint.get(name)
        arr = np.array(initial() if cur is None else cur, np.float32, copy=True)
        self._stroke = (name, self._state(), arr)
        return arr

    def end_stroke(self):
        """Commit the stroke as one undo entry (rolled back if it left non-finite values)."""
        if self._stroke is None:
            return
        name, before, arr = self._stroke
        self._stroke = None
        if not np.all(np.isfinite(arr)):
            self._restore(before)
            raise SceneError(f"{self.path}: fields.{name}: painted values must be finite")
        self.paint[name] = arr.copy()
        self._undo.append((f"paint {name}", before))
        del self._undo[:-UNDO_DEPTH]
        self._redo.clear()
        self.last_label = f"paint {name}"
        self.version += 1

    @contextlib.contextmanager
    def stroke(self, name: str, initial):
        arr = self.begin_stroke(name, initial)
        yield arr
        self.end_stroke()

    @property
    def stroke_field(self):
        return None if self._stroke is None else self._stroke[0]

    # ------------------------------------------------------------------ files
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
                _atomic_write(target, lambda f, a=arr: np.save(f, np.asarray(a, np.float32)))
                self._written.add(fname)
            self._table("fields")[name] = _inline({"type": "vertex", "file": fname})
        self.paint = {}
        text = self.text()
        scene_mod.loads(text, path)                  # never write what cannot be read back
        _atomic_write(path, lambda f: f.write(text.encode("utf-8")))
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
            _atomic_write(os.path.join(d, f"{name}.npy"),
                          lambda f, a=arr: np.save(f, np.asarray(a, np.float32)))
        index = {"fields": sorted(self.paint), "time": time.time()}
        _atomic_write(os.path.join(d, "index.json"), lambda f: f.write(json.dumps(index).encode()))
        text = self.text()
        _atomic_write(os.path.join(d, "scene.toml"), lambda f: f.write(text.encode("utf-8")))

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
    def recover(cls, path: str) -> "Document":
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
        (``files.allow``; other commands need ``--allow-path`` for it, or copy the files)."""
        files.allow([self.base_dir])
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
            fields[name] = _inline({"type": "vertex", "file": f})
        if camera is not None:
            cam = doc["camera"] if "camera" in doc else tomlkit.table()
            cam["origin"], cam["target"], cam["up"] = (clean(list(v)) for v in (
                camera.origin, camera.target, camera.up))
            cam["fov_y"] = clean(camera.fov_y_deg)
            cam["resolution"] = [int(camera.resolution[0]), int(camera.resolution[1])]
            doc["camera"] = cam
        path = os.path.join(folder, os.path.basename(self.path))
        text = tomlkit.dumps(doc)
        scene_mod.loads(text, path)
        _atomic_write(path, lambda f: f.write(text.encode("utf-8")))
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


def _atomic_write(path: str, write):
    """``write(binary file)`` into a temporary file beside ``path``, fsync, then rename
    (``mi_shellnoise.files``: a crash leaves the old file; the file keeps its permissions)."""
    files.atomic_write(path, write)
