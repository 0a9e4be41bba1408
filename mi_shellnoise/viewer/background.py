""""Render reference": the Mitsuba reference of the current view, in a subprocess, never blocking.

``ReferenceJob.start`` writes the document's current state (painted fields included, every
file reference made absolute) with the current view as its camera to a temporary scene and runs

    shellnoise reference TMP.toml -o TMP.exr --spp N --pass-spp P

as a child process (its own interpreter: Mitsuba's JIT and the window's GL never share a
process). The reference command rewrites its EXR atomically after every progressive pass,
with the samples done in the header: ``poll`` (called once a frame, cheap: a stat, and a read
only when the file changed) shows the running mean as it converges and the progress as
spp done / spp asked; the tqdm line on stderr is kept as the log. ``compare`` gives the error
map and the mean LDR-FLIP (``validation.metrics``) of a realtime frame against it.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time as _time

import numpy as np

from .. import settings as settings_mod
from ..imageio import read_exr

TQDM = re.compile(r"(\d+)/(\d+)")


class ReferenceJob:
    def __init__(self, command=None):
        # the command line before "SCENE -o OUT --spp N" (tests substitute a stand-in)
        self.command = list(command or [sys.executable, "-m", "mi_shellnoise", "reference"])
        self.proc = None
        self.state = "idle"             # idle | running | done | failed | cancelled
        self.progress = 0.0
        self.spp_done = 0
        self.spp = 0
        self.image = None               # (H, W, 3) float32, the latest pass
        self.log = ""
        self.started = 0.0
        self.seconds = 0.0
        self.camera = None
        self._dir = None
        self._mtime = None
        self._lines: list[str] = []
        self._lock = threading.Lock()

    @property
    def running(self) -> bool:
        return self.state == "running"

    def start(self, doc, camera, spp: int = 64, pass_spp: int = 8, extra=(), time=None):
        """Start the reference of ``doc`` seen through ``camera`` (fields at ``time``);
        returns at once."""
        self.cleanup()
        self._dir = tempfile.mkdtemp(prefix="shellnoise-ref-")
        scene = doc.write_temporary(self._dir, camera, time)
        self.out = os.path.join(self._dir, "reference.exr")
        # the temporary scene names the document's files by absolute path: allow its folder
        # (and what this process was allowed) in the child's sandbox
        dirs = [doc.base_dir] + list(settings_mod.current().allow_paths)
        allow = [a for d in dirs for a in ("--allow-path", d)]
        cmd = self.command + [scene, "-o", self.out, "--spp", str(int(spp)),
                              "--pass-spp", str(int(min(pass_spp, spp)))] + allow + list(extra)
        self.spp, self.spp_done, self.progress = int(spp), 0, 0.0
        self.image, self.camera, self._mtime, self._lines = None, camera, None, []
        self.started = _time.perf_counter()
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL)
        self.state = "running"
        threading.Thread(target=self._read, args=(self.proc,), daemon=True).start()

    def _read(self, proc):
        buf = b""
        while True:
            ch = proc.stdout.read(1)
            if not ch:
                break
            if ch in b"\r\n":
                if buf.strip():
                    with self._lock:
                        self._lines.append(buf.decode("utf-8", "replace"))
                        del self._lines[:-50]
                buf = b""
            else:
                buf += ch

    def poll(self) -> bool:
        """Update progress and image; returns True when a new image arrived."""
        if self.proc is None:
            return False
        with self._lock:
            self.log = "\n".join(self._lines[-6:])
            last = self._lines[-1] if self._lines else ""
        new = self._load()
        m = TQDM.findall(last)
        if m and self.spp_done < self.spp:
            done, total = map(int, m[-1])
            if total > 0:
                self.progress = max(self.progress, min(done / total, 1.0))
        if self.state == "running":
            self.seconds = _time.perf_counter() - self.started
            rc = self.proc.poll()
            if rc is not None:
                new |= self._load()
                self.state = "done" if rc == 0 and self.image is not None else "failed"
                if self.state == "done":
                    self.progress = 1.0
                elif not self.log:
                    self.log = f"reference exited with status {rc}"
        return new

    def _load(self) -> bool:
        try:
            mt = os.stat(self.out).st_mtime_ns
        except (OSError, AttributeError):
            return False
        if mt == self._mtime:
            return False
        try:
            img, hdr = read_exr(self.out)
        except Exception:       # noqa: BLE001 - replaced while we read: next poll
            return False
        self._mtime = mt
        self.image = np.ascontiguousarray(img[..., :3], np.float32)
        try:
            self.spp_done = int(hdr.get("spp", self.spp))
        except ValueError:
            self.spp_done = self.spp
        self.progress = max(self.progress, min(self.spp_done / max(self.spp, 1), 1.0))
        return True

    def wait(self, timeout: float | None = None) -> str:
        """Block until the job ends (scripts and tests only; the window never calls this)."""
        t0 = _time.perf_counter()
        while self.running:
            self.poll()
            if timeout is not None and _time.perf_counter() - t0 > timeout:
                break
            _time.sleep(0.05)
        self.poll()
        return self.state

    def cancel(self):
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
            self.state = "cancelled"

    def cleanup(self):
        self.cancel()
        if self._dir:
            shutil.rmtree(self._dir, ignore_errors=True)
            self._dir = None


def compare(reference: np.ndarray, frame: np.ndarray) -> dict:
    """Error of a realtime frame (rgb or rgba, linear) against the reference: the per-pixel
    absolute error (mean over rgb), the LDR-FLIP map and their means, and the RMSE."""
    from validation.metrics import flip_map
    ref = np.asarray(reference, np.float64)[..., :3]
    img = np.asarray(frame, np.float64)[..., :3]
    err = np.abs(img - ref).mean(-1)
    fmap, fmean = flip_map(ref, img)
    return {"abs": err, "flip_map": fmap, "flip": fmean, "mean_abs": float(err.mean()),
            "rmse": float(np.sqrt(np.mean((img - ref) ** 2)))}
