"""``shellnoise bench reference``: speed, memory and convergence of the Mitsuba references.

For each scene (default: the fur bunny and the grass, at 256x256), all in one run on one
device (printed first):

* emission-absorption (paper Eq. 5): ``shellnoise_ea`` (exact, this project's ground truth)
  and Mitsuba's ``volprim_rf_basic`` on the kernels exported to ``ellipsoids`` (approximate);
* lit (one directional light, albedo 0.8, isotropic phase, single scattering):
  ``shellnoise_lit`` and Mitsuba's ``volpath`` with its ``heterogeneous`` medium on a
  ``--voxels``^3 voxelization of the same noise (``voxels``), plus ``volpath`` with the
  ``shellnoise`` medium where the kernels are volumetric;
* seconds per spp (median of ``--repeat`` 1-spp passes after a warm-up), camera rays per
  second, device memory of the kernel representation, and the error (relative RMSE) against a
  high-spp render of the exact renderer of the family versus time (spp 1, 2, 4, ...); the
  reference's own noise is estimated from two independent halves;
* the kernel lookup choice: point evaluations of n_a per second by the candidate grid and by
  on-the-fly impulse generation in the 27 neighbour cells, and their memory per kernel;
* ``shellnoise_lit`` kernel cost by requested effect (no light / single / multiple).
"""
from __future__ import annotations

import platform
import statistics
import time

import numpy as np

SCENES = ("fur_bunny", "grass")
LIGHT = {"type": "directional", "direction": [-0.3, -1.0, -0.2],
         "irradiance": {"type": "rgb", "value": [3.0, 3.0, 3.0]}}
ALBEDO = (0.8, 0.8, 0.8)


def configure(p):
    p.add_argument("scenes", nargs="*", default=list(SCENES), help="example names or TOML paths")
    p.add_argument("--resolution", type=int, default=256, metavar="N",
                   help="square image side in pixels (default 256)")
    p.add_argument("--repeat", type=int, default=3,
                   help="timed renders per figure; the median is printed (default 3)")
    p.add_argument("--ref-spp", type=int, default=64, help="spp of the high-spp references")
    p.add_argument("--max-spp", type=int, default=16, help="largest spp of the error curves")
    p.add_argument("--voxels", type=int, default=256, metavar="N",
                   help="side of the N^3 voxelization given to volpath's heterogeneous "
                   "medium (default 256)")
    p.add_argument("--budget", type=float, default=90.0, help="seconds per error curve")
    p.add_argument("--lookup-only", action="store_true", help="only the kernel lookup rates")
    p.add_argument("--max-nulls", type=float, default=5000.0, help="skip the shellnoise medium "
                   "when majorant x diagonal exceeds this")
    p.add_argument("--quick", action="store_true", help="128x128, small references (smoke)")
    p.add_argument("--slab", action="store_true", help="only: the speed anchor, a "
                   "slab of 3k Gaussians at 128x128")
    p.add_argument("--oracle", action="store_true", help="only: convergence of shellnoise_ea "
                   "against the float64 oracle on the explicit scene (48x48)")


def _mb(b):
    return f"{b / 2**20:.1f} MB"


def _rel(img, ref):
    return float(np.sqrt(np.mean((img - ref) ** 2)) / max(ref.mean(), 1e-12))


class Method:
    """A render function ``render(spp, seed) -> (H, W, 3)`` with a name and its memory: a
    ``reference.Reference`` (the methods ``shellnoise reference`` runs) or a Mitsuba scene +
    integrator (the lit baselines under the bench's own light)."""

    def __init__(self, name, render, memory):
        self.name, self._render, self.memory = name, render, memory

    @classmethod
    def of_scene(cls, name, mi, scene, integrator, memory):
        def render(spp, seed):
            return mi.render(scene, integrator=integrator, spp=int(spp), seed=int(seed))
        return cls(name, render, memory)

    def render(self, spp, seed):
        return np.array(self._render(spp, seed), np.float64)[..., :3]

    def time_spp(self, repeat):
        """Median seconds of one 1-spp pass after a warm-up pass (one pass when slow)."""
        t = time.perf_counter()
        self.render(1, 999)                                  # compile / warm-up
        if time.perf_counter() - t > 10:
            repeat = 1
        ts = []
        for r in range(repeat):
            t = time.perf_counter()
            self.render(1, 1000 + r)
            ts.append(time.perf_counter() - t)
        return statistics.median(ts)

    def curve(self, ref, max_spp, budget=np.inf):
        out, total, acc, n, spp = [], 0.0, None, 0, 1
        while n < max_spp and total < budget:
            t = time.perf_counter()
            img = self.render(spp, 7 + n)
            total += time.perf_counter() - t
            acc = img * spp if acc is None else acc + img * spp
            n += spp
            out.append((n, total, _rel(acc / n, ref)))
            spp = n
        return out


def _mitsuba():
    import drjit as dr
    import mitsuba as mi
    import mi_shellnoise.mitsuba
    if mi.variant() is None:
        mi.set_variant("llvm_ad_rgb")
    mi_shellnoise.mitsuba.register()
    return mi, dr


def run(args):
    mi, dr = _mitsuba()
    from .. import scene as scene_mod
    if args.quick:
        args.resolution, args.ref_spp, args.max_spp, args.voxels = 128, 16, 4, 128
    if args.oracle:
        return oracle_convergence(mi, dr, scene_mod)
    if args.slab:
        return slab_anchor(mi, args.repeat)
    threads = dr.thread_count() if hasattr(dr, "thread_count") else "?"
    print(f"device: {platform.processor() or platform.machine()}, {threads} threads, "
          f"Mitsuba {mi.__version__} {mi.variant()} (Dr.Jit LLVM on CPU); "
          f"{args.resolution}x{args.resolution}")
    for name in args.scenes:
        path = name if name.endswith(".toml") else scene_mod.example_scene(name)
        sc = scene_mod.load(path).with_camera(resolution=(args.resolution, args.resolution))
        t = time.perf_counter()
        sn = sc.noise()
        gs = sn.gaussians()
        t_gen = time.perf_counter() - t
        kernels = len(np.unique(gs.impulse))
        flat = bool(np.any(gs.flat))
        print(f"\n== {sc.name or name}: {kernels} kernels, {len(gs)} Gaussians "
              f"({'flat' if flat else 'volumetric'}), generated in {t_gen:.1f} s (numpy)")
        families, local, shift, scene_of = _methods(mi, sc, gs, kernels, args)
        if not args.lookup_only:
            for family, methods in families:
                _compare(family, methods, sc.camera, args)
        if not flat:
            from ..mitsuba.data import build_tracer
            _lookup(sn, local, len(gs), kernels, args, build_tracer, mi, dr)
        if not args.lookup_only:
            _effects(mi, local, sc.camera, shift, [float(v) for v in sc.background], scene_of,
                     args)
    return 0


def _methods(mi, sc, gs, kernels, args):
    """The compared methods, by family; prints their set-up costs. Returns (families, the
    Gaussians relative to the scene's shift, the shift, scene_of(extra) -> Mitsuba scene)."""
    from ..mitsuba import voxels
    from ..mitsuba.data import memory
    from ..mitsuba.ellipsoids import bytes_per_kernel
    from ..mitsuba.reference import Reference, centred
    from ..mitsuba.render import medium_box, scene_dict
    cam = sc.camera
    local, shift = centred(gs)

    def scene_of(extra):
        return mi.load_dict(scene_dict(cam, 1, shift, extra))

    t = time.perf_counter()
    ea = Reference(sc, "ea", gaussians=gs, noise_only=True)
    t_build = time.perf_counter() - t
    mem = memory(ea.integrator.tracer)
    t = time.perf_counter()
    vp = Reference(sc, "volprim", gaussians=gs, noise_only=True)
    t_bvh = time.perf_counter() - t
    ea_m = Method("shellnoise_ea (exact)", ea.render, mem["total_bytes"])
    vp_m = Method("volprim_rf_basic (ellipsoids)", vp.render, bytes_per_kernel() * len(gs))
    # lit family: black background (Mitsuba's volpath sees no backdrop without an emitter,
    # and an environment emitter would also light the noise), the bench's own light
    lit = mi.load_dict({"type": "shellnoise_lit", "albedo": mi.ScalarColor3f(*ALBEDO),
                        "max_depth": 2})
    lit.set_gaussians(local)
    lit_m = Method.of_scene("shellnoise_lit (exact T)", mi, scene_of({"sun": LIGHT}), lit,
                            mem["total_bytes"])
    t = time.perf_counter()
    sig, col, lo, hi = voxels.voxelize(local, args.voxels)
    t_vox = time.perf_counter() - t
    het = voxels.heterogeneous_dict(sig, col, lo, hi, ALBEDO)
    vol_m = Method.of_scene(f"volpath heterogeneous {args.voxels}^3", mi,
                            scene_of({"sun": LIGHT, "noise": medium_box(het, lo, hi)}),
                            mi.load_dict({"type": "volpath", "max_depth": 2}),
                            voxels.nbytes(args.voxels))
    lit_family = [lit_m, vol_m]
    skip_medium = None
    if not np.any(gs.flat):
        med = mi.load_dict({"type": "shellnoise", "albedo": mi.ScalarColor3f(*ALBEDO)})
        med.set_gaussians(local)
        diag = float(np.linalg.norm(np.subtract(med.bbox_hi, med.bbox_lo)))
        nulls = med.majorant * diag          # tentative collisions of a crossing ray
        if nulls > args.max_nulls:
            skip_medium = (f"volpath shellnoise medium: skipped, global majorant "
                           f"{med.majorant:.3g} x diagonal {diag:.3g} = {nulls:.3g} "
                           "tentative collisions per ray (one majorant per ray)")
        else:
            lit_family.append(Method.of_scene(
                "volpath shellnoise medium", mi,
                scene_of({"sun": LIGHT, "noise": medium_box(med, med.bbox_lo, med.bbox_hi)}),
                mi.load_dict({"type": "volpath", "max_depth": 2}), mem["total_bytes"]))
    print(f"setup: candidate grid {t_build:.2f} s ({mem['entries_per_gaussian']:.1f} "
          f"entries/Gaussian, {mem['bytes_per_gaussian']:.0f} B/Gaussian, "
          f"{mem['bytes_per_gaussian'] * len(gs) / kernels:.0f} B/kernel, total "
          f"{_mb(mem['total_bytes'])}); ellipsoids scene {t_bvh:.2f} s; "
          f"voxelization {t_vox:.1f} s")
    if skip_medium:
        print(skip_medium)
    return (("emission-absorption", [ea_m, vp_m]), ("lit", lit_family)), local, shift, scene_of


def _compare(family, methods, cam, args):
    """Speed and error against time of each method, against the first one's converged image."""
    exact = methods[0]
    rays = cam.width * cam.height
    t = time.perf_counter()
    a = exact.render(args.ref_spp // 2, 101)
    b = exact.render(args.ref_spp // 2, 202)
    t_ref = time.perf_counter() - t
    ref = 0.5 * (a + b)
    noise = float(np.sqrt(np.mean((a - b) ** 2)) / 2 / max(ref.mean(), 1e-12))
    print(f"-- {family}: reference {exact.name} {args.ref_spp} spp in {t_ref:.1f} s, "
          f"its own relative RMSE {noise:.4f}")
    print(f"   {'method':34s} {'s/spp':>8s} {'Mrays/s':>8s} {'memory':>10s}  "
          "rel. RMSE vs reference at (spp, s)")
    base = None
    for m in methods:
        s = m.time_spp(args.repeat)
        base = base or s
        curve = m.curve(ref, args.max_spp, args.budget)
        pts = "  ".join(f"({n},{tt:.2f}s) {e:.4f}" for n, tt, e in curve)
        print(f"   {m.name:34s} {s:8.3f} {rays / s / 1e6:8.3f} {_mb(m.memory):>10s}  "
              f"{pts}   [x{s / base:.2f} time of {exact.name.split()[0]}]")


def _lookup(sn, local, n_gauss, kernels, args, build_tracer, mi, dr):
    """Point evaluations of n_a: candidate grid vs on-the-fly impulses (27 neighbours)."""
    rng = np.random.default_rng(0)
    P = 1 << 18
    x = local.mean[rng.integers(0, n_gauss, P)] + rng.normal(0, 0.5, (P, 3)) * \
        np.median(local.scale[:, 0])
    tr = build_tracer(local)
    xs = mi.Point3f(*x.T.astype(np.float32))
    out = {}

    def rate(f):
        dr.eval(f())
        dr.sync_thread()
        ts = []
        for _ in range(args.repeat):
            t = time.perf_counter()
            dr.eval(f())
            dr.sync_thread()                 # the LLVM backend runs kernels asynchronously
            ts.append(time.perf_counter() - t)
        return P / statistics.median(ts)
    out["candidate grid"] = (rate(lambda: tr.noise_at(xs)[0]),
                             (tr.rec.nbytes + tr.grid.nbytes) / kernels)
    if getattr(sn, "cells", None) is not None:
        from ..mitsuba.impulses import DeviceShell
        ds = DeviceShell(sn)
        shift = 0.5 * (sn.gaussians().mean.min(0) + sn.gaussians().mean.max(0))
        xw = mi.Point3f(*(x + shift).T.astype(np.float32))
        out["on-the-fly impulses"] = (rate(lambda: ds.noise_at(xw)[0]), ds.nbytes / kernels)
    print("-- kernel lookup (n_a at points near the shell): " + "; ".join(
        f"{k}: {r / 1e6:.2f} M points/s, {b:.0f} B/kernel" for k, (r, b) in out.items()))


def _effects(mi, local, cam, shift, bg, scene_of, args):
    """shellnoise_lit by requested effect: what the kernel costs (s/spp)."""
    rows = []
    for label, extra, props in (
            ("no light (EA kernel)", {}, {"albedo": mi.ScalarColor3f(*ALBEDO)}),
            ("light, max_depth 2", {"sun": LIGHT}, {"albedo": mi.ScalarColor3f(*ALBEDO),
                                                    "max_depth": 2}),
            ("light, max_depth 4", {"sun": LIGHT}, {"albedo": mi.ScalarColor3f(*ALBEDO),
                                                    "max_depth": 4}),
            ("light, max_depth 4, fibre", {"sun": LIGHT}, {"albedo": mi.ScalarColor3f(*ALBEDO),
                                                           "max_depth": 4, "phase": "fibre"})):
        integ = mi.load_dict({"type": "shellnoise_lit", "background": mi.ScalarColor3f(bg),
                              **props})
        integ.set_gaussians(local)
        m = Method.of_scene(label, mi, scene_of(extra), integ, 0)
        rows.append(f"{label}: {m.time_spp(args.repeat):.3f}")
    print("-- shellnoise_lit s/spp by requested effect: " + "; ".join(rows))


def oracle_convergence(mi, dr, scene_mod, res=48, max_spp=1024):
    """Error of shellnoise_ea against the float64 oracle versus spp and seconds, and its
    transmittance at pixel centres against the oracle's (exact: float32 rounding only)."""
    from ..model import oracle
    from ..mitsuba.reference import Reference
    sc = scene_mod.load(scene_mod.example_scene("explicit")).with_camera(resolution=(res, res))
    gs = sc.noise().gaussians()
    bg = np.asarray(sc.background, float)
    t = time.perf_counter()
    ref = oracle.render(gs, sc.camera, bg, spp_grid=8)
    t_or = time.perf_counter() - t
    ref16 = oracle.render(gs, sc.camera, bg, spp_grid=4)
    print(f"oracle (float64, 8x8 box grid per pixel) {res}x{res}: {t_or:.1f} s; its grid error "
          f"(4x4 vs 8x8) {_rel(ref16, ref):.4f}")
    r = Reference(sc, "ea", gaussians=gs)
    acc, n, total, spp, rows = None, 0, 0.0, 1, []
    while n < max_spp:
        t = time.perf_counter()
        img = r.render(spp, 31 + n).astype(np.float64)
        total += time.perf_counter() - t
        acc = img * spp if acc is None else acc + img * spp
        n += spp
        rows.append(f"{n} spp {total:.2f} s: {_rel(acc / n, ref):.4f}")
        spp = n
    print("shellnoise_ea rel. RMSE vs oracle: " + "; ".join(rows))
    # transmittance through pixel centres, absorption only
    d = sc.camera.pixel_rays().reshape(-1, 3)
    o = np.asarray(sc.camera.origin, float) - r.shift
    local = type(gs)(gs.mean - r.shift, gs.frame, gs.scale, gs.mass, gs.colour, gs.truncation)
    T_or = np.array([oracle.ray_radiance(local, o, di)[1] for di in d])
    s = mi.load_dict({"type": "independent"})
    s.seed(0, len(d))
    _, T, _, _ = r.integrator.tracer.radiance(mi.Point3f(*np.tile(o, (len(d), 1)).T.astype(
        np.float32)), mi.Vector3f(*d.T.astype(np.float32)), mi.Float(np.inf), s)
    T = np.array(T)
    print(f"transmittance at pixel centres, 1 spp: max |T - T_oracle| = "
          f"{np.abs(T - T_or).max():.2e} (min T {T_or.min():.3g}; float32 rounding)")
    return 0


def slab_anchor(mi, repeat=5):
    """The speed anchor: 1.5k two-Gaussian impulses (3k Gaussians) in a slab, 128x128, where a
    biased jittered ray-marcher ran 22 ms/spp and volpath on a 256^3 heterogeneous voxelization
    0.7 s/spp on this kind of machine (docs/REFERENCE.md)."""
    from ..camera import Camera
    from ..model.gaussian import GaussianSet
    from ..mitsuba.render import scene_dict
    rng = np.random.default_rng(0)
    n = 3000
    R = np.linalg.qr(rng.normal(size=(n, 3, 3)))[0]
    gs = GaussianSet(rng.uniform([-1, -1, -0.1], [1, 1, 0.1], (n, 3)), R,
                     rng.uniform(0.01, 0.03, (n, 3)), rng.uniform(4e-4, 1.2e-3, n),
                     rng.uniform(0.3, 1, (n, 3)))
    cam = Camera(origin=(0, -2.5, 2.0), target=(0, 0, 0), up=(0, 0, 1), resolution=(128, 128))
    ea = mi.load_dict({"type": "shellnoise_ea"})
    ea.set_gaussians(gs)
    m = Method.of_scene("shellnoise_ea", mi, mi.load_dict(scene_dict(cam)), ea, 0)
    s = m.time_spp(repeat)
    img = m.render(4, 0)
    print(f"slab anchor (3k Gaussians, 128x128): shellnoise_ea {s * 1e3:.1f} ms/spp "
          f"({128 * 128 / s / 1e6:.2f} M rays/s), mean opacity {img.mean():.3f}")
    return 0
