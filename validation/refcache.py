"""Converged references, cached by scene hash and model version, with their own noise measured.

A reference is kept as two independent half-sample images A and B (disjoint seeds, ``spp/2``
samples each); the reference is their mean R = (A + B) / 2. Each pixel of A and B is an
independent estimate of the same expectation E with variance v / (spp/2), so

    E|A - B|^2 = 2 v / (spp/2),   E|R - E|^2 = v / spp = E|A - B|^2 / 4

and ``noise_rmse = rms(A - B) / 2`` is an unbiased (in the square) estimate of the reference's
RMSE against its own converged limit. A method whose RMSE against R is e sees sqrt(e^2 +
noise^2) in expectation: at noise <= e / 10 that inflates e by at most 0.5%, the suite's
convergence rule (docs/VALIDATION.md). ``refine`` adds samples to both halves until the estimate is under
a target, predicting the count from noise ~ 1 / sqrt(spp).

Cache key: sha256 of the case's content (every Gaussian's parameters, the camera, the
background: what the scene file and the impulse model produce, so a change in either shows),
of ``MODEL_VERSION`` (the source of the closed forms and the oracle, which define the radiance
being converged to) and of the reference renderer's own name and version. An entry holds
the halves ``a-<spp>.exr``, ``b-<spp>.exr`` (linear float32) and ``meta.json`` (spp, noise,
seconds, next seed, the halves' file names), each written atomically and ``meta.json`` last:
an interrupted save leaves the entry as it was (the meta names the halves of its own sample
count), and the halves it no longer names are removed after it.
"""
from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mi_shellnoise import files, imageio

from . import images

_MODEL_FILES = ("gaussian.py", "oracle.py")
MAX_SAMPLES_PER_CALL = 1 << 25     # pixel samples per render call (memory of a wavefront)


def model_version() -> str:
    """Hash of the model's rendering closed forms (mi_shellnoise/model/gaussian.py, oracle.py)."""
    from mi_shellnoise import model
    h = hashlib.sha256()
    for name in _MODEL_FILES:
        h.update((Path(model.__file__).parent / name).read_bytes())
    return h.hexdigest()[:16]


def hash_gaussians(h, gs) -> None:
    for k in ("mean", "frame", "scale", "mass", "colour"):
        h.update(np.ascontiguousarray(getattr(gs, k), np.float64).tobytes())
    h.update(repr(float(gs.truncation)).encode())


def case_hash(case) -> str:
    """sha256 of what the reference image depends on in a case: Gaussians, camera, background."""
    h = hashlib.sha256()
    hash_gaussians(h, case.gaussians())
    cam = case.camera
    h.update(repr((tuple(map(float, cam.origin)), tuple(map(float, cam.target)),
                   tuple(map(float, cam.up)), float(cam.fov_y_deg), tuple(map(int, cam.resolution)),
                   tuple(map(float, case.background)))).encode())
    h.update(getattr(case, "shot_key", lambda: "")().encode())   # lit cases: the shot
    return h.hexdigest()


def noise_estimate(a: np.ndarray, b: np.ndarray) -> float:
    """RMSE of (a + b) / 2 against its expectation, from two independent half images."""
    d = np.asarray(a, np.float64) - np.asarray(b, np.float64)
    return float(np.sqrt(np.mean(d ** 2)) / 2)


@dataclass
class Reference:
    """A cached reference: halves, their mean, and how converged it is."""

    key: str
    a: np.ndarray
    b: np.ndarray
    spp: int                    # total over both halves
    seconds: float              # render time spent on it, all refinements
    next_seed: int
    renderer: str
    cached: bool = False        # True when it came from disk unchanged
    meta: dict = field(default_factory=dict)

    @property
    def image(self) -> np.ndarray:
        return (0.5 * (self.a.astype(np.float64) + self.b)).astype(np.float32)

    @property
    def noise_rmse(self) -> float:
        return noise_estimate(self.a, self.b)

    def noise_flip(self) -> float:
        """FLIP between the halves: how visible the remaining noise is (an upper bound)."""
        from . import metrics
        return metrics.flip(self.a, self.b)


class RefCache:
    """References on disk under ``root/<key>/``; ``renderer`` is a reference adapter with
    ``name``, ``version()`` and ``render(case, spp, seed) -> (H, W, 3)`` (the mean of ``spp``
    samples; different seeds give independent images)."""

    def __init__(self, root):
        self.root = Path(root)

    def key(self, case, renderer) -> str:
        h = hashlib.sha256()
        for part in (case_hash(case), model_version(), renderer.name, renderer.version()):
            h.update(part.encode())
            h.update(b"\0")
        return h.hexdigest()[:24]

    def load(self, key: str):
        d = self.root / key
        try:
            meta = json.loads((d / "meta.json").read_text())
            a, b = (imageio.read_exr(d / f)[0][..., :3]
                    for f in meta.get("halves", ("a.exr", "b.exr")))
        except (OSError, ValueError, KeyError, TypeError):
            return None
        return Reference(key, a, b, int(meta["spp"]), float(meta["seconds"]),
                         int(meta["next_seed"]), meta["renderer"], True, meta)

    def save(self, ref: Reference, extra: dict | None = None) -> None:
        d = self.root / ref.key
        d.mkdir(parents=True, exist_ok=True)
        halves = [f"a-{ref.spp}.exr", f"b-{ref.spp}.exr"]
        images.write_exr(d / halves[0], ref.a)
        images.write_exr(d / halves[1], ref.b)
        meta = dict(ref.meta, spp=ref.spp, seconds=ref.seconds, next_seed=ref.next_seed,
                    renderer=ref.renderer, noise_rmse=ref.noise_rmse, halves=halves,
                    **(extra or {}))
        ref.meta = meta
        files.write_text(d / "meta.json", json.dumps(meta, indent=1))    # the entry's commit
        for f in d.glob("[ab]*.exr"):
            if f.name not in halves:
                f.unlink(missing_ok=True)

    def get(self, case, renderer, spp: int) -> Reference:
        """The cached reference with at least ``spp`` samples, rendering only what is missing."""
        key = self.key(case, renderer)
        ref = self.load(key)
        if ref is None:
            ref = self._render(key, case, renderer, None, max(2, spp))
        elif ref.spp < spp:
            ref = self._render(key, case, renderer, ref, spp - ref.spp)
        return ref

    def refine(self, case, renderer, ref: Reference, target_noise: float, max_spp: int,
               budget_s: float = np.inf, aim: float = 0.8) -> Reference:
        """Add samples until ``ref.noise_rmse <= aim * target_noise`` (the margin keeps a rerun,
        whose e_min may differ in the last bits, from refining again), ``max_spp`` or the time
        budget is reached; ``converged`` records ``noise <= target_noise``. The count comes
        from noise ~ 1 / sqrt(spp); where the margin does not fit in what is left of the budget,
        the target itself is aimed at, and the time per sample is the last render's (the first
        render's includes compilation)."""
        start = time.perf_counter()
        goal = aim * target_noise
        per_spp = ref.seconds / max(ref.spp, 1)
        while ref.noise_rmse > goal and ref.spp < max_spp:
            def more(level, factor):        # samples to add for noise <= level, in pairs
                want = ref.spp * (ref.noise_rmse / max(level, 1e-30)) ** 2 * factor
                return int(min(max_spp, max(want, ref.spp + 2))) - ref.spp + 1 & ~1
            add = int(min(max_spp, 2 ** np.ceil(np.log2(ref.spp + max(more(goal, 1.2), 2))))) \
                - ref.spp
            left = budget_s - (time.perf_counter() - start)
            if per_spp * add > left:            # the target itself, or what fits, in pairs
                add = more(target_noise, 1.1)
                if per_spp * add > left:
                    add = int(left / max(per_spp, 1e-9)) // 2 * 2
                if add < 2:
                    break
            t = time.perf_counter()
            ref = self._render(ref.key, case, renderer, ref, add)
            per_spp = (time.perf_counter() - t) / add
        ref.meta["target_noise"] = float(target_noise)
        ref.meta["converged"] = bool(ref.noise_rmse <= target_noise)
        self.save(ref)
        return ref

    def _render(self, key, case, renderer, ref, add: int) -> Reference:
        """Add ``add`` samples (half to each half image), in calls of at most
        ``MAX_SAMPLES_PER_CALL`` pixel samples, every call with its own seed."""
        half = max(1, (add + 1) // 2)
        seed = 0 if ref is None else ref.next_seed
        per_call = max(1, MAX_SAMPLES_PER_CALL // (case.camera.width * case.camera.height))
        t = time.perf_counter()
        halves = []
        for _ in range(2):
            acc, done = 0.0, 0
            while done < half:
                n = min(per_call, half - done)
                acc = acc + np.asarray(renderer.render(case, n, seed), np.float64) * n
                seed, done = seed + 1, done + n
            halves.append(acc / half)
        a, b = halves
        dt = time.perf_counter() - t
        if ref is not None:
            n = ref.spp // 2
            a = (ref.a * n + a * half) / (n + half)
            b = (ref.b * n + b * half) / (n + half)
        new = Reference(key, a.astype(np.float32), b.astype(np.float32),
                        (0 if ref is None else ref.spp) + 2 * half,
                        (0.0 if ref is None else ref.seconds) + dt, seed, renderer.name,
                        False, {} if ref is None else dict(ref.meta))
        self.save(new)
        return new
