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

Saving, autosave, recovery and the temporary copy for a reference render are the file side,
``saving.py`` (``DocumentFiles``, which ``Document`` extends).
"""
from __future__ import annotations

import contextlib
import hashlib
import os

import numpy as np
import tomlkit

from .. import scene as scene_mod
from ..camera import Camera
from ..model.kernel import MAX_GAUSSIANS
from ..model.shell import CellSizeError, check_cell_size
from ..scene import SceneError
from .saving import DocumentFiles, clean, inline, write_camera

UNDO_DEPTH = 200
SHELL_KEYS = tuple(sorted(scene_mod.SCHEMA["shell"] - {"kernel"}))    # the scene's schema
GAUSSIAN_KEYS = tuple(sorted(scene_mod.GAUSSIAN_KEYS))


class Document(DocumentFiles):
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
        from .. import guests
        guests.refuse(self.scene, "the viewer")      # it edits and draws one noise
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
            sc.check_fields()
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
            self._table(table)[key] = inline(v) if isinstance(v, dict) else v

    def set_shell(self, **kv):
        """Cell size, impulses per cell, seed, height offset [min, max], jitters, profile..."""
        bad = set(kv) - set(SHELL_KEYS)
        if bad:
            raise SceneError(f"{self.path}: shell: not editable here: {sorted(bad)}")
        with self.edit("shell " + ", ".join(kv)):
            t = self._table("shell")
            for k, v in kv.items():
                v = clean(v)
                t[k] = inline(v) if isinstance(v, dict) else v

    def set_profile(self, spec):
        """``"uniform"`` or a profile table ({type = "spot", radius, softness} ...)."""
        self.set_shell(profile=spec)

    def set_field(self, name: str, spec):
        """A field as data: a constant, an expression, a wind table...; drops painted values."""
        with self.edit(f"fields.{name}"):
            self.paint.pop(name, None)
            v = clean(spec)
            self._table("fields")[name] = inline(v) if isinstance(v, dict) else v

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
            write_camera(self._table("camera"), cam)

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
