"""The hard-case suite: where renderers break (docs/VALIDATION.md).

Every case is a small explicit GaussianSet with a camera. Every available renderer renders it
and gets a verdict:

- ``finite``: no NaN/inf pixel;
- ``in_bounds``: every pixel within [min, max] of the Gaussians' colours and the background,
  per channel (+1e-3): emission-absorption radiance is a convex mix of them (L = sum_i w_i c_i
  + T L_bg with sum_i w_i + T = 1), and so is every splatting approximation of it;
- ``rmse_oracle``: RMSE against the float64 oracle where one is computable (pixel centres, what
  the realtime methods sample; they run with ``lowpass=0`` so that they compute the same
  thing), or against a closed form (one colour: L = c (1 - T) + T L_bg exactly, T from the
  closed-form optical depth, which scales to a million Gaussians). Mitsuba's box-filtered
  pixels are held to the oracle's 4x4-grid box filter.
- ``pass``: finite and in bounds, and under the method's ``TOLERANCE`` where one is stated
  (pixel-centre cases only: a low-pass is not a box filter):
  ``sorted`` (exact for kernels that do not overlap along a ray, float32: 2e-3) and
  ``mitsuba_ea`` (unbiased: 4 x its half-sample noise estimate + 5e-3 for the 4x4 grid's own
  box-filter error). WBOIT, hybrid, instancing are approximations: their error is reported.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from mi_shellnoise.camera import Camera
from mi_shellnoise.model.gaussian import GaussianSet, along_ray

RES = (32, 32)
TOLERANCE = {"sorted": 2e-3}
MITSUBA_SPP = 64


@dataclass
class HardCase:
    name: str
    description: str
    build: object                 # () -> GaussianSet
    camera: Camera
    background: tuple = (0.1, 0.1, 0.1)
    oracle: str = "centre"        # "centre" | "closed" (one colour) | "none"
    box: int = 0                  # >0: compare box-filtered pixels (oracle box x box grid;
                                  # realtime with its low-pass on)


def _rot(axis, a):
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def _sheet_edge_on():
    # sheets in planes containing the camera ray direction exactly (normal _|_ view) and tilted
    # by 1e-6, 1e-3 rad: the optical depth is unbounded at 0, opacity must saturate, not NaN
    frames = [_rot((0, 1, 0), np.pi / 2) @ _rot((1, 0, 0), t) for t in (0.0, 1e-6, 1e-3)]
    return GaussianSet([(-0.5, 0, 0), (0, 0, 0), (0.5, 0, 0)], frames, [(0.15, 0.3, 0.0)] * 3,
                       [0.05] * 3, [(0.9, 0.3, 0.1), (0.2, 0.8, 0.3), (0.3, 0.4, 0.9)])


def _grazing_sheets():
    rng = np.random.default_rng(3)
    n = 40
    mean = np.c_[rng.uniform(-0.8, 0.8, n), np.zeros(n), rng.uniform(-0.8, 0.8, n)]
    frames = [_rot((0, 0, 1), rng.uniform(-0.3, 0.3)) @ _rot((1, 0, 0), np.pi / 2) for _ in range(n)]
    return GaussianSet(mean, frames, np.tile([0.06, 0.12, 0.0], (n, 1)), np.full(n, 0.02),
                       rng.uniform(0.2, 0.9, (n, 3)))


def _near_singular():
    # scales down to 1e-7 of the largest: not flat, not well-conditioned; plus covariances with
    # eigenvalue ratios 1e-14 (from_covariance must make them exact sheets, not NaN)
    f = [np.eye(3), _rot((1, 1, 0), 0.7), _rot((0, 1, 1), 1.1)]
    a = GaussianSet([(-0.4, 0, 0), (0, 0.2, 0), (0.4, 0, 0)], f,
                    [(0.2, 0.1, 1e-7 * 0.2), (0.25, 0.25, 1e-5), (0.15, 1e-4, 0.3)],
                    [0.05, 0.08, 0.04], [(0.8, 0.2, 0.2), (0.2, 0.8, 0.2), (0.2, 0.2, 0.8)])
    R = _rot((1, 2, 3), 0.4)
    cov = np.stack([R @ np.diag([0.04, 0.01, 1e-16]) @ R.T, R @ np.diag([0.02, 0.02, 0.02 * 1e-13]) @ R.T])
    b = GaussianSet.from_covariance([(0, -0.35, 0), (0.3, -0.3, 0.1)], cov, [0.05, 0.05],
                                    [(0.9, 0.9, 0.2), (0.2, 0.9, 0.9)])
    return GaussianSet.concat([a, b])


FAR = np.array([1e5, -1e5, 1e5])


def _far_away():
    rng = np.random.default_rng(4)
    n = 12
    q, _ = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    return GaussianSet(FAR + rng.uniform(-0.5, 0.5, (n, 3)), q, rng.uniform(0.05, 0.15, (n, 3)),
                       rng.uniform(0.01, 0.03, n), rng.uniform(0.1, 0.9, (n, 3)))


def _million_one_pixel(n=1_000_000):
    rng = np.random.default_rng(5)
    q, _ = np.linalg.qr(rng.normal(size=(1024, 3, 3)))
    return GaussianSet(rng.normal(0, 0.004, (n, 3)), q[rng.integers(0, 1024, n)],
                       rng.uniform(0.001, 0.003, (n, 3)), np.full(n, 2e-10),
                       np.tile([0.9, 0.6, 0.2], (n, 1)))


def _subpixel():
    # sigma ~0.05 px (support 0.3 px) at 16x16, optical depth ~1 through the centre: the pixel
    # centre misses most, the box filter sees them all (the oracle's 8x8 grid resolves them)
    rng = np.random.default_rng(6)
    n = 150
    q, _ = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    sig = rng.uniform(0.005, 0.008, (n, 3))
    return GaussianSet(rng.uniform(-1, 1, (n, 3)) * (1, 1, 0.3), q, sig,
                       2 * np.pi * sig[:, 0] * sig[:, 1], rng.uniform(0.3, 1.0, (n, 3)))


def _inside():
    # a shell of volumetric blobs around the origin, the camera at its centre
    rng = np.random.default_rng(7)
    n = 60
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    q, _ = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    big = GaussianSet([(0, 0, 0)], np.eye(3)[None], [(0.5, 0.5, 0.5)], [0.3], [(0.2, 0.3, 0.8)])
    return GaussianSet.concat([GaussianSet(d * 0.6, q, rng.uniform(0.05, 0.12, (n, 3)),
                                           rng.uniform(0.002, 0.006, n),
                                           rng.uniform(0.2, 0.9, (n, 3))), big])


def _empty():
    return GaussianSet(np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros(0),
                       np.zeros((0, 3)))


def cases(full: bool = False) -> list[HardCase]:
    cam = Camera((0, 0, 3), (0, 0, 0), (0, 1, 0), 40.0, RES)
    return [
        HardCase("flat_edge_on", "three sheets seen exactly edge-on (tilts 0, 1e-6, 1e-3 rad)",
                 _sheet_edge_on, Camera((0, 0, 3), (0, 0, 0), (0, 1, 0), 30.0, RES)),
        HardCase("grazing_view", "40 grass-like sheets seen 0.5 deg above their ground plane",
                 _grazing_sheets, Camera((0, 0.026, 3), (0, 0, 0), (0, 1, 0), 40.0, RES)),
        HardCase("near_singular", "scale ratios 1e-7..1e-4 and rank-deficient covariances",
                 _near_singular, cam),
        HardCase("far_1e5", "12 Gaussians at 1e5 units from the origin, camera 2 units away",
                 _far_away, Camera(tuple(FAR + (0, 0, 2.0)), tuple(FAR), (0, 1, 0), 40.0, RES)),
        HardCase("million_one_pixel", "1M kernels of one colour inside one pixel (closed form)",
                 _million_one_pixel,
                 Camera((0, 0, 5), (0, 0, 0), (0, 1, 0), 40.0, (33, 33)), (0.1, 0.1, 0.1),
                 "closed"),
        HardCase("subpixel", "150 kernels of sigma 0.05 px against the 8x8 box-filtered oracle",
                 _subpixel, Camera((0, 0, 3), (0, 0, 0), (0, 1, 0), 40.0, (16, 16)), box=8),
        HardCase("camera_inside", "camera at the centre of a shell of blobs, inside a big one",
                 _inside, Camera((0, 0, 0), (0, 0, -1), (0, 1, 0), 90.0, RES)),
        HardCase("empty", "no Gaussians (density 0 everywhere): the background exactly",
                 _empty, cam, (0.3, 0.5, 0.7)),
    ]


def bounds(gs, background):
    cols = np.concatenate([gs.colour, np.asarray(background, np.float64)[None]])
    return cols.min(0), cols.max(0)


def closed_form_one_colour(gs, camera, background) -> np.ndarray:
    """Pixel-centre image of Gaussians that all have one colour: L = c (1 - T) + T L_bg,
    T = exp(-sum of closed-form optical depths): exact, and cheap for a million Gaussians."""
    c = gs.colour[0]
    bg = np.asarray(background, np.float64)
    d = camera.pixel_rays().reshape(-1, 3)
    o = np.asarray(camera.origin, np.float64)
    cen = gs.mean.mean(0)
    rad = np.linalg.norm(gs.mean - cen, axis=1).max() + gs.support_radius().max()
    out = np.tile(bg, (len(d), 1))
    for k, dk in enumerate(d):
        v = cen - o
        if np.linalg.norm(v - (v @ dk) * dk) > rad:
            continue                                    # misses the bounding sphere
        tau = along_ray(gs, o, dk).optical_depth(0.0, np.inf).sum()
        T = np.exp(-tau)
        out[k] = c * (1 - T) + bg * T
    return out.reshape(camera.height, camera.width, 3)


def oracle_image(hc: HardCase, gs, grid: int = 1):
    from mi_shellnoise.model import oracle
    if hc.oracle == "closed":
        return closed_form_one_colour(gs, hc.camera, hc.background) if grid == 1 else None
    if hc.oracle == "none":
        return None
    return oracle.render(gs, hc.camera, hc.background, spp_grid=grid)


def _as_case(hc, gs):
    from .cases import Case
    return Case("hard", hc.name, hc.camera, hc.background, lambda: gs, None, hc.description)


def run(methods: dict, full: bool = False, log=print, only=None) -> list[dict]:
    """Every available method on every hard case; one verdict dict each."""
    out = []
    for hc in cases(full):
        if only and hc.name not in only:
            continue
        gs = hc.build()
        lo, hi = bounds(gs, hc.background)
        case = _as_case(hc, gs)
        refs = {}
        for name, m in methods.items():
            rec = {"case": hc.name, "method": name, "gaussians": len(gs)}
            t = time.perf_counter()
            try:
                if m.family == "reference":
                    from .refcache import noise_estimate
                    s = m.open(case)
                    spp = MITSUBA_SPP if name == "mitsuba_ea" else 4   # volprim: no tolerance
                    a, ms = s.frame(spp=spp // 2)
                    b, _ = s.frame(spp=spp // 2)
                    img = 0.5 * (a.astype(np.float64) + b)
                    noise = noise_estimate(a, b) if np.all(np.isfinite(img)) else None
                    grid = hc.box or 4
                    rec["knobs"] = {"spp": spp}
                else:
                    # the defaults in use (measured table), pixel centres against a
                    # pixel-centre oracle
                    knobs = dict(getattr(m, "default_knobs", dict)())
                    if m.family == "realtime" and name != "raymarch" and not hc.box:
                        knobs["lowpass"] = 0.0
                    s = m.open(case)
                    img, ms = s.frame(**knobs)
                    grid, noise = (hc.box or 1), None
                    rec["knobs"] = knobs
                s.close()
            except Exception as e:
                rec.update({"pass": False, "error": f"{type(e).__name__}: {e}",
                            "note": f"raised {type(e).__name__}: {str(e)[:120]}"})
                out.append(rec)
                log(f"[hard {hc.name}] {name}: FAIL ({rec['note']})")
                continue
            img = np.asarray(img, np.float64)
            finite = bool(np.all(np.isfinite(img)))
            inb = bool(finite and np.all(img >= lo - 1e-3) and np.all(img <= hi + 1e-3 + 1e-3 * hi))
            rec.update(finite=finite, in_bounds=inb, ms=ms)
            if grid not in refs:
                try:
                    refs[grid] = oracle_image(hc, gs, grid)
                except Exception as e:
                    refs[grid] = None
                    rec["note"] = f"no oracle: {type(e).__name__}: {e}"
            ref = refs[grid]
            tol = None if hc.box else TOLERANCE.get(name)      # EWA low-pass != box filter
            if name == "mitsuba_ea" and noise is not None:      # exact (volprim is not)
                tol = 4 * noise + 5e-3
            if ref is not None and finite:
                rec["rmse_oracle"] = float(np.sqrt(np.mean((img - ref) ** 2)))
            elif ref is None:
                rec["note"] = f"no oracle for a {grid}x{grid} box filter here"
            rec["tolerance"] = tol
            ok = finite and inb
            if tol is not None and rec.get("rmse_oracle") is not None:
                ok = ok and rec["rmse_oracle"] <= tol
            rec["pass"] = bool(ok)
            if not finite:
                rec["note"] = f"{int((~np.isfinite(img)).sum())} non-finite values"
            elif not inb:
                rec["note"] = f"range [{img.min():.3g}, {img.max():.3g}] outside [{lo.min():.3g}, {hi.max():.3g}]"
            out.append(rec)
            log(f"[hard {hc.name}] {name}: {'pass' if ok else 'FAIL'} "
                f"rmse={rec.get('rmse_oracle')} ({time.perf_counter() - t:.1f} s)")
    return out
