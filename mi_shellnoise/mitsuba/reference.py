"""The Mitsuba reference renderer: a prepared scene + integrator per method (``Reference``) and
the progressive, resumable pass loop (``run_passes``) behind ``shellnoise reference``
(command line: ``mi_shellnoise.commands.reference``).

The render is a sequence of passes of ``--pass-spp`` samples each; pass k uses the Mitsuba
seed ``pass_seed(seed, k)`` whatever happened before, so an interrupted render continued with
``--resume`` is the same image as an uninterrupted one of the same total spp (the running mean
is rounded to float32 after every pass on both paths, so they agree bit for bit). After every
pass the running mean is written atomically (temporary file + rename) to the output, in the
format its suffix names (``imageio.write_image``: ``.exr`` linear, ``.png`` 8-bit sRGB); the
EXR's header carries ``spp``, ``passes``, ``pass_spp``, ``seed``, ``scene_hash``, ``method``,
``seconds`` and the resolution; ``--resume`` checks them against the command line. Only an
EXR can be resumed: a PNG holds neither the float running mean nor, exactly, its pixels
(``check_resume_format`` refuses ``--resume`` with a PNG output before any work: render to
``.exr`` and add ``--png`` for viewing).

Methods (``--method``), and what each can honour (a method that cannot honour the scene
raises ``MethodError``, one line, instead of returning another image):

* ``path`` the volumetric path tracer ``shellnoise_path`` over the whole shot (body, objects,
  environment, every light type, the noise as an exactly tracked medium); inside, it traces
  only the kernel the scene needs (``path_integrator.choose_kernel``: ``ea``, ``lit`` or the
  general loop), which the renderer reports as ``kernel``.
* ``ea`` the exact emission-absorption integrator (``shellnoise_ea``): scenes without lights
  or environment (surfaces occlude, unlit: black).
* ``lit`` the lit integrator (``shellnoise_lit``: [[light]] point / directional, material and
  phase): scenes with such lights and no surfaces, environment, spot or area lights.
* ``auto`` (default): ``path`` when the scene has lights or an environment, else ``ea``.
* ``volprim`` Mitsuba's own ``volprim_rf_basic`` on the kernels exported to an ``ellipsoids``
  shape (the baseline a Mitsuba user reaches for: approximate, unlit), ``medium`` ``volpath``
  with the ``shellnoise`` medium (volumetric kernels, isotropic or hg phase) and the shot.

``noise_only=True`` renders the noise alone in a void (no body, objects, environment or
lights; the backdrop kept): what the realtime renderers draw, so what validation compares.
"""
from __future__ import annotations

import os
import sys
import time

import numpy as np

from .. import imageio

REFERENCE_METHODS = ("auto", "path", "ea", "lit", "volprim", "medium")
GENERATIONS = ("render", "upfront")   # the noise generated as rays reach it, or all first
VERSION = "1"


def pass_seed(seed: int, k: int) -> int:
    """Mitsuba seed of pass k (distinct for every (seed, k) with k < 2^20)."""
    return (int(seed) * 1048576 + int(k)) % (2 ** 32)


def centred(gs):
    """(``gs`` with means relative to the centre of their bounds, that centre): the float64
    shift of a whole scene, so that kernels far from the origin keep float32 precision."""
    shift = 0.5 * (gs.mean.min(0) + gs.mean.max(0)) if len(gs) else np.zeros(3)
    return type(gs)(gs.mean - shift, gs.frame, gs.scale, gs.mass, gs.colour, gs.truncation,
                    gs.impulse), shift


def check_variant(variant: str) -> None:
    """A one-line error for a variant the plugins do not run on (``SUPPORTED_VARIANTS``), one
    this Mitsuba build lacks, or one whose backend this machine lacks (a CUDA variant without a
    CUDA device); the message lists only the variants that work here."""
    import mitsuba as mi
    from . import SUPPORTED_VARIANTS
    usable = [v for v in SUPPORTED_VARIANTS if v in mi.variants() and _has_backend(v)]
    if variant in usable:
        return
    why = ("needs a CUDA device, and this machine has none" if variant in SUPPORTED_VARIANTS
           and variant in mi.variants() else "is not a variant the shellnoise plugins run on"
           if variant in mi.variants() else "is not a variant of this Mitsuba build")
    raise ValueError(f"--variant: {variant!r} {why}; expected "
                     f"{' or '.join(usable) or 'llvm_ad_rgb (not in this Mitsuba build)'}")


def _has_backend(variant: str) -> bool:
    if not variant.startswith("cuda"):
        return True
    import drjit as dr
    try:
        return bool(dr.has_backend(dr.JitBackend.CUDA))
    except Exception:            # noqa: BLE001 - no CUDA driver at all
        return False


class MethodError(ValueError):
    """A method that cannot honour the scene (one line: what it would drop, what to use)."""


def choose_method(scene, method: str, noise_only: bool = False) -> str:
    """The method for ``--method`` (``auto`` resolved); raises ``MethodError`` where the method
    would silently drop part of the scene."""
    lights = [] if noise_only else list(scene.lights)
    env = None if noise_only else scene.environment
    surfaces = [] if noise_only else scene.surfaces()
    if method == "auto":
        method = "path" if (lights or env is not None) else "ea"
    name = scene.path
    if scene.guests and (method != "path" or noise_only):
        n = len(scene.guests)
        raise MethodError(f"{name}: noise: {n} placed noise{'s' if n > 1 else ''} "
                          f"([[noise]]): --method {method}{' --noise-only' if noise_only else ''}"
                          " renders one noise only; the production path tracer (method path, "
                          "the scene lit) renders them all")
    if method == "ea" and (lights or env is not None):
        raise MethodError(f"{name}: --method ea ignores the scene's "
                          f"{'environment' if env is not None else 'lights'} (emission-"
                          "absorption only): use --method path (auto), or --noise-only")
    if method == "lit":
        if not lights:
            raise MethodError(f"{name}: --method lit: the scene has no [[light]] (the image would "
                              "be the unlit one): add a light, or use --method ea")
        why = ("its environment" if env is not None else "its surfaces" if surfaces else
               next((f"{L.type} lights" for L in lights if L.type in ("spot", "area")), None))
        if why:
            raise MethodError(f"{name}: --method lit cannot render {why} (lights the noise "
                              "only): use --method path (auto)")
    if method == "volprim" and (lights or env is not None or surfaces):
        raise MethodError(f"{name}: --method volprim draws the kernels only, unlit: the scene's "
                          "lights / environment / surfaces would be dropped (use --noise-only)")
    return method


class Reference:
    """A prepared Mitsuba scene + integrator for one scene and method; ``render(spp, seed)``
    returns the (H, W, 3) mean of ``spp`` samples (the reference adapter validation uses)."""

    def __init__(self, scene, method: str = "auto", variant: str | None = None,
                 camera=None, gaussians=None, cell_factor=None, noise_only: bool = False,
                 generation: str = "render", budget: int | None = None):
        import mitsuba as mi
        # a variant the user already set is kept; none set: the LLVM one (or the one asked for)
        variant = variant or mi.variant() or "llvm_ad_rgb"
        if mi.variant() != variant:
            check_variant(variant)
            if variant.startswith("llvm"):
                from . import llvm
                llvm.require()         # a clear error, not an abort, without libLLVM >= 16
            mi.set_variant(variant)
        from . import register
        register()
        from . import render as mrender
        self.mi, self.scene = mi, scene
        self.method = choose_method(scene, method, noise_only)
        self.kernel = self.method
        self.camera = camera or scene.camera
        self.source = None
        if generation not in GENERATIONS:
            raise ValueError(f"generation: expected one of {', '.join(GENERATIONS)}, got "
                             f"{generation!r}")
        if generation == "render" and gaussians is None and not scene.explicit and \
                self.method in ("path", "ea", "lit"):
            from .. import regions
            d = regions.definition(scene)
            V = np.asarray(d.mesh.vertices, np.float64)
            self.shift = 0.5 * (V.min(0) + V.max(0))
            self.source = regions.ProceduralSource(d, self.shift)
            gs = local = None
        else:
            gs = scene.noise().gaussians() if gaussians is None else gaussians
            local, self.shift = centred(gs)
        self.gaussians = gs
        bg = [float(v) for v in scene.background]
        extra = {}
        shot = {} if noise_only else None
        if self.method == "path":
            from .path_integrator import choose_kernel
            from .shot import shot_entries
            shot = shot_entries(scene, self.shift)
            alb = [float(v) for v in scene.material.albedo]
            ph = scene.material.phase
            from .phase import Phase
            p = Phase.from_scene(ph)
            self.noise = mi.load_dict({"type": "shellnoise", "albedo": mi.ScalarColor3f(alb),
                                       **p.props()})
            self.guest_noises, budget = self._guests(scene, generation, budget, cell_factor)
            if self.source is not None:
                self.noise.set_source(self.source, budget, cell_factor)
            else:
                self.noise.set_gaussians(local, cell_factor)
            extra = dict(shot, noise=self.noise)
            extra.update({f"noise_{i + 1}": g for i, g in enumerate(self.guest_noises)})
            md = int(scene.render.get("max_depth", -1))
            self.integrator = mi.load_dict({"type": "shellnoise_path", "max_depth": md,
                                            "background": mi.ScalarColor3f(bg)})
            self.kernel = choose_kernel(int(not self.noise.empty) + len(self.guest_noises), bool(
                scene.lights or scene.environment is not None), self.noise.emission, bool(
                scene.surfaces() or any(L.type == "area" for L in scene.lights)),
                scene.environment is not None, md)
        elif self.method in ("ea", "lit"):
            props = {"type": "shellnoise_" + self.method, "background": mi.ScalarColor3f(bg)}
            if self.method == "lit":
                from .lit_integrator import lit_props, scene_lights
                props.update(lit_props(scene))
                extra = scene_lights(scene, self.shift)
            elif not noise_only:     # surfaces occlude (unlit)
                from .shot import shot_entries
                extra = shot_entries(scene, self.shift, lights=False, environment=False)
            self.integrator = mi.load_dict(props)
            if self.source is not None:
                self.integrator.set_source(self.source, budget, cell_factor)
            else:
                self.integrator.set_gaussians(local, cell_factor)
        elif self.method == "volprim" and len(gs) == 0:      # `ellipsoids` refuses 0 shapes
            self.bg = np.asarray(bg, np.float32)
            self.integrator = mi.load_dict({"type": "volprim_rf_basic", "max_depth": 256,
                                            "srgb_primitives": False})
            self.background_only = True
        elif self.method == "volprim":
            from .ellipsoids import ellipsoids_dict
            eye = np.asarray(self.camera.origin, float) - self.shift
            extra = {"noise": ellipsoids_dict(local, eye)}
            self.bg = np.asarray(bg, np.float32)
            if np.any(self.bg):          # volprim adds no background: composite it
                self.alpha_scene = mi.load_dict(mrender.scene_dict(
                    self.camera, 1, self.shift, {"noise": ellipsoids_dict(local, eye, True)}))
            self.integrator = mi.load_dict({"type": "volprim_rf_basic", "max_depth": 256,
                                            "srgb_primitives": False})
        elif self.method == "medium":
            from .medium import medium_scene
            extra, integ, backdrop = medium_scene(local, bg, scene, self.shift, noise_only)
            self.integrator = mi.load_dict(integ)
            if backdrop is not None:     # T * background, composited (see medium_scene)
                self.backdrop_scene = mi.load_dict(mrender.scene_dict(self.camera, 1,
                                                                      self.shift, backdrop))
                self.backdrop_integrator = mi.load_dict({"type": "volpath", "max_depth": 1})
        else:
            raise ValueError(f"unknown method {self.method!r}")
        self.mi_scene = mi.load_dict(mrender.scene_dict(self.camera, 1, self.shift, extra))

    def _guests(self, scene, generation: str, budget, cell_factor) -> tuple[list, int | None]:
        """(the ``shellnoise`` objects of the scene's placed noises (``guests.Guest``) in
        this renderer's frame, the host noise's budget): render-time generation gives each
        guest a pool with an equal share of the budget, the host's noise keeps the rest."""
        if not scene.guests:
            return [], budget
        from .. import regions, resources
        from .phase import Phase
        total = budget if budget is not None else resources.budget()[0]
        share = int(total) // (len(scene.guests) + 1)
        out = []
        for g in scene.guests:
            gs = g.scene
            n = self.mi.load_dict({"type": "shellnoise", "albedo": self.mi.ScalarColor3f(
                [float(v) for v in gs.material.albedo]), "density_scale": g.density_scale,
                **Phase.from_scene(gs.material.phase).props()})
            if generation == "render":
                src = regions.ProceduralSource(regions.definition(gs), self.shift, g.to_world)
                n.set_source(src, share, cell_factor)
            else:
                local = gs.noise().gaussians().transformed(g.to_world)
                local.mean = local.mean - self.shift
                n.set_gaussians(local, cell_factor)
            out.append(n)
        return out, int(total) - share * len(scene.guests)

    @property
    def pools(self) -> list:
        """The region pools of the noises this renderer generates as rays reach them."""
        tracers = [getattr(getattr(self, "noise", None), "tracer", None),
                   getattr(self.integrator, "tracer", None)] + [
                       getattr(n, "tracer", None) for n in getattr(self, "guest_noises", [])]
        return [t.grid.pool for t in tracers if t is not None and t.grid.paged]

    @property
    def gaussian_count(self) -> int:
        """The Gaussians this renderer holds: all of them (expanded up front), or those
        generated so far (render-time generation: each Gaussian once per region it reaches)."""
        if self.gaussians is not None:
            return len(self.gaussians)
        return sum(p.stats["gaussians generated"] for p in self.pools)

    def generation_log(self) -> str | None:
        """What render-time generation made so far, in one line (None: the noise was
        expanded up front)."""
        lines = []
        for p in self.pools:
            st = p.stats
            lines.append(f"generated {st['regions generated']} regions of the "
                         f"{len(p.occupied)} the mesh may reach ({st['gaussians generated']} "
                         f"Gaussians, {len(p.empty_regions)} found empty), {st['evicted']} "
                         f"evicted; pool peak {st['peak bytes'] / 2**20:.1f} MB of a "
                         f"{p.budget / 2**20:.0f} MB budget")
        return "; ".join(lines) if lines else None

    def render(self, spp: int, seed: int) -> np.ndarray:
        img = self.mi.render(self.mi_scene, integrator=self.integrator, spp=int(spp),
                             seed=int(seed))
        img = np.array(img, np.float32)[..., :3]
        if getattr(self, "background_only", False):
            return img + self.bg
        if getattr(self, "backdrop_scene", None) is not None:
            img = img + np.array(self.mi.render(self.backdrop_scene,
                                                integrator=self.backdrop_integrator,
                                                spp=int(spp), seed=int(seed) ^ 0x5BD1E995),
                                 np.float32)[..., :3]
        if getattr(self, "alpha_scene", None) is not None:
            alpha = np.array(self.mi.render(self.alpha_scene, integrator=self.integrator,
                                            spp=int(spp), seed=int(seed)), np.float32)[..., :1]
            img = img + (1.0 - np.clip(alpha, 0.0, 1.0)) * self.bg
        return img


def header_of(scene, method, seed, pass_spp, cam) -> dict:
    return {"scene_hash": scene.content_hash(), "method": method, "seed": str(seed),
            "pass_spp": str(pass_spp), "resolution": f"{cam.width}x{cam.height}",
            "shellnoise_reference": VERSION}


# what --resume compares, most specific first: a changed resolution also changes the scene
# hash (the camera is part of the scene), so it is named rather than the hash
RESUME_KEYS = ("resolution", "method", "seed", "pass_spp", "shellnoise_reference",
               "scene_hash")


def resume_state(out: str, header: dict):
    """(image, header, spp, passes, seconds) of the render to continue in ``out``; a
    ``ValueError`` naming the first setting that differs from ``header``."""
    try:
        img, hdr = imageio.read_exr(out)
        done, k = int(hdr["spp"]), int(hdr["passes"])
        seconds = float(hdr.get("seconds", 0.0))
    except (OSError, RuntimeError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"--resume: {out} is not a render of this command (cannot read its "
                         f"spp and passes: {type(e).__name__}); render it anew without "
                         "--resume or name another output") from None
    for key in [k for k in RESUME_KEYS if k in header] + [k for k in header
                                                          if k not in RESUME_KEYS]:
        if hdr.get(key) != header[key]:
            what = {"scene_hash": "the scene (or a file it reads) differs: scene_hash",
                    "resolution": "resolution"}.get(key, key)
            raise ValueError(f"--resume: {out} was rendered with {what} = {hdr.get(key)!r}, "
                             f"this command has {header[key]!r}; use the same settings, or "
                             "drop --resume to start anew")
    if img.shape[:2] != tuple(int(v) for v in header.get("resolution", "0x0").split("x")[::-1]):
        raise ValueError(f"--resume: {out} holds a {img.shape[1]}x{img.shape[0]} image, its "
                         f"header says {header.get('resolution')}")
    return img, hdr, done, k, seconds


def merge_pass(mean, done: int, img, n: int) -> np.ndarray:
    """The running mean after one more pass of ``n`` spp (``img``) on ``done`` spp (``mean``),
    rounded to float32: every path (one process, --resume, the farm) merges through this, in
    pass order, which is why they agree bit for bit."""
    prev = np.zeros_like(img, np.float64) if mean is None else mean.astype(np.float64)
    return ((prev * done + img.astype(np.float64) * n) / (done + n)).astype(np.float32)


def check_resume_format(out: str) -> None:
    """Refuse (one line) to resume into an output that cannot hold the running mean."""
    if imageio.image_format(out, "--output") != "exr":
        raise ValueError(f"--resume: {out} is a PNG, which cannot hold the float running mean "
                         "of the passes; render to an .exr output to resume (--png NAME.png "
                         "adds an image for viewing)")


def read_resume(out: str, header: dict, spp: int | None = None):
    """(mean, spp done, passes done, seconds) of a render to continue in ``out`` (nothing
    there: (None, 0, 0, 0.0)); a ``ValueError`` if ``out`` was rendered with other settings
    (``resume_state``); a ``ValueError`` for a PNG output (``check_resume_format``). A render
    that ended with a short pass (fewer than ``pass_spp`` samples) continued to more than its
    ``spp`` continues from the passes before it (its ``prefix`` layer, ``write_render``), as
    an uninterrupted render of ``spp`` does."""
    check_resume_format(out)
    if not os.path.exists(out):
        return None, 0, 0, 0.0
    img, hdr, done, k, seconds = resume_state(out, header)
    if spp is not None and spp > done and "prefix_spp" in hdr:
        if int(hdr["prefix_spp"]) == 0:                 # one short pass: start anew
            return None, 0, 0, 0.0
        try:
            pre = imageio.read_exr(out, PREFIX)[0]
            return (pre.astype(np.float32), int(hdr["prefix_spp"]), int(hdr["prefix_passes"]),
                    float(hdr.get("prefix_seconds", 0.0)))
        except (OSError, RuntimeError, ValueError, KeyError, TypeError, AttributeError):
            raise ValueError(f"--resume: {out}: its last pass is short of --pass-spp and the "
                             "image before it cannot be read; render it anew without "
                             "--resume") from None
    return img.astype(np.float32), done, k, seconds


PREFIX = "prefix"      # the EXR layer of the mean before a short last pass


def write_render(out: str, mean, header: dict, done: int, k: int, seconds: float,
                 prefix=None) -> None:
    """The running mean after ``k`` passes (``done`` spp) to ``out``; ``prefix``: (mean, spp,
    passes, seconds) before a last pass shorter than ``pass_spp``, kept as the ``prefix``
    layer so that ``--resume`` to more spp redoes that pass at full length (the same image
    as an uninterrupted render, bit for bit)."""
    hdr = dict(header, spp=done, passes=k, seconds=f"{seconds:.3f}")
    if prefix is None or imageio.image_format(out) != "exr":     # a PNG cannot be resumed
        imageio.write_image(out, mean, hdr)
        return
    pm, ps, pk, psec = prefix
    hdr.update(prefix_spp=ps, prefix_passes=pk, prefix_seconds=f"{psec:.3f}")
    imageio.write_exr(out, mean, hdr, layers={PREFIX: pm} if pm is not None else None)


def pass_image(renderer, k: int, n: int, seed: int, where: str = ""):
    """Pass ``k`` of a render: ``n`` spp with the seed ``pass_seed(seed, k)``. Returns (image,
    seconds); non-finite pixels are a bug (RuntimeError naming ``where`` and the pass)."""
    t = time.perf_counter()
    img = renderer.render(n, pass_seed(seed, k))
    seconds = time.perf_counter() - t
    if not np.all(np.isfinite(img)):
        raise RuntimeError(f"{where}pass {k}: non-finite pixels (a bug: please report)")
    return img, seconds


def plan_passes(spp: int, pass_spp: int, done: int = 0, k: int = 0) -> list[tuple[int, int]]:
    """(pass index, spp of the pass) of the passes still to render from ``done`` spp in ``k``
    passes: what ``run_passes`` renders one by one and the farm renders as tasks."""
    out = []
    while done < spp:
        n = min(pass_spp, spp - done)
        out.append((k, n))
        done, k = done + n, k + 1
    return out


def run_passes(renderer, out: str, spp: int, pass_spp: int, seed: int, header: dict,
               resume: bool = False, quiet: bool = False, stop_after: int | None = None,
               png: str | None = None) -> dict:
    """Render passes until ``spp``, writing the running mean after each (see module doc).
    ``stop_after``: stop after that many new passes (tests simulate an interruption)."""
    from tqdm import tqdm
    mean, done, k, seconds = None, 0, 0, 0.0
    if resume:
        mean, done, k, seconds = read_resume(out, header, spp)
    bar = tqdm(total=spp, initial=min(done, spp), unit="spp", disable=quiet, file=sys.stderr,
               desc=os.path.basename(out))
    new = 0
    while done < spp and (stop_after is None or new < stop_after):
        n = min(pass_spp, spp - done)
        img, dt = pass_image(renderer, k, n, seed)
        prefix = (mean, done, k, seconds) if n < pass_spp else None
        seconds += dt
        mean = merge_pass(mean, done, img, n)
        done, k, new = done + n, k + 1, new + 1
        write_render(out, mean, header, done, k, seconds, prefix)
        bar.update(n)
    bar.close()
    if png and mean is not None:
        imageio.write_png(png, mean)
    return {"spp": done, "passes": k, "seconds": seconds, "image": mean}
