"""The progressive reference on a Ray cluster (``shellnoise reference ... --farm``): its passes
are tasks, merged by the driver in pass order, so the image is bit for bit the one a single
process renders with the same spp, pass_spp and seed (``reference.run_passes``).

- Pass k renders ``n_k`` spp with the seed ``pass_seed(seed, k)``, whatever ran before, so
  passes are independent tasks; ``reference.merge_pass`` folds them into the float32 running
  mean in order of k, as the single-process loop does.
- The driver generates the Gaussians once and puts them (and the scene) in Ray's object store;
  each worker process builds its Mitsuba tracer once (``farm.worker_cache``) and renders every
  pass it is given with it.
- The output EXR holds the merged prefix of passes (the same header as a single-process
  render: ``--resume`` works across both), rewritten at most every ``write_every`` seconds
  (ZIP compression of a large frame is the driver's main serial cost) and when complete. Every
  finished pass is kept in the sidecar folder ``OUTPUT.passes/`` (one uncompressed ``.npz``
  per pass with the render's header) until the EXR holds it, so a driver killed and restarted
  with ``--resume`` redoes no finished pass; the folder is removed when the render is
  complete.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import sys
import time
import zipfile

import numpy as np

from .. import farm as farm_mod
from .. import imageio
from . import set_threads
from .reference import merge_pass, pass_image, plan_passes, read_resume, write_render


def sidecar_dir(out: str) -> str:
    return os.fspath(out) + ".passes"


def _pass_path(side: str, k: int) -> str:
    return os.path.join(side, f"pass_{k:06d}.npz")


def save_pass(side: str, k: int, img, header: dict) -> None:
    """Pass k's image with the render's header, uncompressed (a 1920x1080 pass: 0.1 s, where
    a ZIP-compressed EXR takes about 1 s of the driver's serial time), written atomically."""
    os.makedirs(side, exist_ok=True)
    with imageio.atomic_path(_pass_path(side, k)) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, image=np.asarray(img, np.float32),
                     header=np.array(json.dumps(header, sort_keys=True)))


def glob_passes(side: str) -> list[str]:
    """The pass files in the sidecar folder ``side``."""
    if not os.path.isdir(side):
        return []
    return [n for n in os.listdir(side) if n.startswith("pass_") and n.endswith(".npz")]


def load_sidecar(side: str, header: dict, plan: dict) -> dict:
    """{k: (image, seconds)} of the finished passes in ``side`` that belong to this render
    (same header, a pass of the plan with its spp); anything else there is ignored."""
    have = {}
    if not os.path.isdir(side):
        return have
    for name in sorted(os.listdir(side)):
        if not (name.startswith("pass_") and name.endswith(".npz")):
            continue
        try:
            with np.load(os.path.join(side, name), allow_pickle=False) as z:
                hdr = json.loads(str(z["header"]))
                img = z["image"].astype(np.float32)
            k, n = int(hdr["pass"]), int(hdr["pass_spp_rendered"])
        except (OSError, KeyError, ValueError, TypeError, zipfile.BadZipFile):
            continue                               # unreadable: rendered again
        if plan.get(k) == n and all(hdr.get(key) == val for key, val in header.items()):
            have[k] = (img, float(hdr.get("seconds", 0.0)))
    return have


def render_pass(key: str, scene_h, gs_h, method: str, variant: str, threads: int,
                k: int, n: int, seed: int, noise_only: bool = False,
                generation: str = "render") -> dict:
    """Task: pass k (n spp) on this worker's tracer, built on its first pass."""
    set_threads(threads)

    def build():
        from .reference import Reference
        gs = None if gs_h is None else farm_mod.get(gs_h)
        return Reference(farm_mod.get(scene_h), method, variant, gaussians=gs,
                         noise_only=noise_only, generation=generation)

    t0 = time.perf_counter()
    r, built = farm_mod.worker_cache(key, build)
    t1 = time.perf_counter()
    img, seconds = pass_image(r, k, n, seed)
    return {"k": k, "n": n, "image": img, "seconds": seconds, "build_s": t1 - t0,
            "built": built, "worker": farm_mod.worker_id()}


def run_farm_passes(farm, scene, method: str, variant: str, out: str, spp: int, pass_spp: int,
                    seed: int, header: dict, resume: bool = False, quiet: bool = False,
                    png: str | None = None, write_every: float = 5.0,
                    noise_only: bool = False, generation: str = "render") -> dict:
    """``run_passes`` on a farm (``method``: resolved, not ``auto``); see the module doc."""
    import copy
    from tqdm import tqdm
    side = sidecar_dir(out)
    mean, done, k0, seconds = read_resume(out, header, spp) if resume else (None, 0, 0, 0.0)
    if not resume and os.path.isdir(side):
        shutil.rmtree(side)
    plan = plan_passes(spp, pass_spp, done, k0)
    spp_of = dict(plan)
    have = load_sidecar(side, header, spp_of) if resume else {}
    todo = [(k, n) for k, n in plan if k not in have]
    reused = k0 + len(have)
    total = k0 + len(plan)
    stats = {"rendered": 0, "builds": 0, "build_s": 0.0, "reused_passes": reused,
             "driver_s": 0.0}

    written = {"k": k0, "t": time.perf_counter()}

    def advance(next_k, mean, done, seconds):
        """Merge the finished passes that continue the prefix; write the EXR when it grew and
        ``write_every`` seconds went by (or the render is complete), then drop the passes it
        now holds from the sidecar."""
        k, prefix = next_k, None
        while k in have:
            img, s = have.pop(k)
            if spp_of[k] < pass_spp:                 # the short last pass (write_render)
                prefix = (mean, done, k, seconds)
            mean, done, seconds = merge_pass(mean, done, img, spp_of[k]), done + spp_of[k], \
                seconds + s
            k += 1
        now = time.perf_counter()
        if k > written["k"] and (k == total or now - written["t"] >= write_every):
            write_render(out, mean, header, done, k, seconds, prefix)
            for j in range(written["k"], k):
                if os.path.exists(_pass_path(side, j)):
                    os.unlink(_pass_path(side, j))
            written.update(k=k, t=now)
        return k, mean, done, seconds

    next_k, mean, done, seconds = advance(k0, mean, done, seconds)
    if todo:
        # a procedural noise is generated on each worker as its walks reach it (the same
        # image: regions' lists do not depend on what is resident); explicit Gaussians travel
        procedural = not scene.explicit and method in ("path", "ea", "lit") and \
            generation == "render"
        gs = None if procedural else scene.noise().gaussians()
        bare = copy.copy(scene)
        bare._noise = None                          # the Gaussians travel on their own
        if bare.path != "<memory>":                 # workers may run in another folder
            bare.path = os.path.abspath(bare.path)
        scene_h, gs_h = farm.put(bare), (None if gs is None else farm.put(gs))
        key = f"{header['scene_hash']}/{header['method']}/{variant}/{header['resolution']}"
        args = [(key, scene_h, gs_h, method, variant, farm.threads, k, n, seed, noise_only,
                 generation) for k, n in todo]
        bar = tqdm(total=total, initial=total - len(todo), unit="pass", disable=quiet,
                   file=sys.stderr, desc=os.path.basename(out))
        try:
            for _, res in farm.map(render_pass, args):
                t = time.perf_counter()
                k = res["k"]
                save_pass(side, k, res["image"], dict(header, **{
                    "pass": k, "pass_spp_rendered": res["n"], "seconds": res["seconds"]}))
                have[k] = (res["image"], res["seconds"])
                stats["rendered"] += 1
                stats["builds"] += bool(res["built"])
                stats["build_s"] += res["build_s"] if res["built"] else 0.0
                next_k, mean, done, seconds = advance(next_k, mean, done, seconds)
                stats["driver_s"] += time.perf_counter() - t       # serial: bounds the speed-up
                bar.update(1)
        except farm_mod.FarmError as e:
            msg = str(e)
            if isinstance(e, farm_mod.HeadLost):    # what finished is on disk: say so
                written["t"] = -math.inf            # the merged prefix into the EXR now
                advance(next_k, mean, done, seconds)
                kept = written["k"] + len(glob_passes(side))
                msg += (f"; the {kept} finished pass(es) are kept ({out}, {side}/): run the "
                        "same command with --resume to finish")
            path = getattr(scene, "path", "")
            raise farm_mod.FarmError(msg if not path or msg.startswith(path) else
                                     f"{path}: {msg}") from None
        finally:
            bar.close()
    if os.path.isdir(side) and next_k == total:
        shutil.rmtree(side, ignore_errors=True)
    if png and mean is not None:
        imageio.write_png(png, mean)
    return dict(stats, spp=done, passes=next_k, seconds=seconds, image=mean,
                workers=len(farm.workers))
