"""Fibre (hair) scattering: the float64 model (energy by quadrature, exact sampling by chi^2),
its Dr.Jit twin (golden agreement, same samples, chi^2, finite everywhere), the ``hair`` phase
inside ``shellnoise_lit`` (renders the far-field phase) and the scene keys."""
import numpy as np
import pytest
from scipy import stats

from mi_shellnoise.model import fibre as F

import mi_shellnoise.mitsuba  # (libLLVM before the LLVM backend starts)
import drjit as dr
import mitsuba as mi

mi.set_variant("llvm_ad_rgb")
mi_shellnoise.mitsuba.register()

from mi_shellnoise.mitsuba.fibre import HairLobes  # noqa: E402
from mi_shellnoise.mitsuba.phase import Phase  # noqa: E402

CLEAR = [F.HairParams(0, 0, 0.3, 0.3), F.HairParams(0, 0, 0.2, 0.5, scale_tilt=6, eta=1.4),
         F.HairParams(0, 0, 0.6, 0.15, scale_tilt=-3)]
PIGMENTED = [F.HairParams(1.3, 0.2, 0.3, 0.3), F.HairParams.from_melanin(0.8, 0.6, scale_tilt=4)]


def unit(a):
    a = np.asarray(a, np.float64)
    return a / np.linalg.norm(a, axis=-1, keepdims=True)


# (wi, t): oblique, perpendicular to the strand, nearly along it
DIRS = [(unit([0.7, -0.3, 0.2]), unit([0.2, 0.5, 0.84])),
        (unit([1.0, 0.0, 0.0]), unit([0.0, 0.0, 1.0])),
        (unit([0.05, 0.1, -1.0]), unit([0.0, 0.3, 0.95]))]


def sphere_grid(t, nth=64, nph=256):
    """Quadrature of the sphere in the fibre frame of t: Gauss-Legendre in theta (the lobes are
    analytic in theta), midpoint in phi (periodic); directions and solid-angle weights."""
    x, y = F.frame(t)
    g, gw = np.polynomial.legendre.leggauss(nth)
    th = g * np.pi / 2
    ph = (np.arange(nph) + 0.5) / nph * 2 * np.pi - np.pi
    TH, P = np.meshgrid(th, ph, indexing="ij")
    c = np.cos(TH)
    w = (c * np.cos(P))[..., None] * x + (c * np.sin(P))[..., None] * y + np.sin(TH)[..., None] * t
    dw = np.broadcast_to((gw * np.pi / 2 * np.cos(th))[:, None] * (2 * np.pi / nph), TH.shape)
    return w, dw


def V(a):
    return mi.Vector3f(*np.asarray(a, np.float32).reshape(-1, 3).T)


# ---------------------------------------------------------------------------- float64 model

@pytest.mark.parametrize("params", CLEAR + PIGMENTED)
def test_energy_by_quadrature(params):
    """int S dw = sum_p A_p (= 1 exactly without pigment); int pdf dw = 1; int S/a dw = 1."""
    for d, t in DIRS:
        w, dw = sphere_grid(t)
        for h in (-0.9, 0.0, 0.6):
            S = F.scatter(d, w, t, h, params)
            a = F.albedo(d, t, h, params)
            integral = np.sum(S * dw[..., None], axis=(0, 1))
            assert np.allclose(integral, a, rtol=1e-6), (integral, a)
            assert np.allclose(np.sum(S / a * dw[..., None], axis=(0, 1)), 1.0, rtol=1e-6)
            assert abs(np.sum(F.pdf(d, w, t, h, params) * dw) - 1) < 1e-6
            if params.sigma_a.max() == 0:
                assert np.allclose(a, 1.0, atol=1e-12)
            else:
                assert np.all(a < 0.9)


def test_lobes_are_where_hair_shading_puts_them():
    """R peaks on the specular cone tilted by 2 alpha; TT forward (wo = -wi: the light went
    through); TRT redder than R (it crossed the pigment twice); more melanin: darker."""
    p = F.HairParams(1.0, 0.3, 0.15, 0.3, scale_tilt=5)
    wi, t = unit([1, 0, 0.3]), np.array([0.0, 0.0, 1.0])
    sin_i = wi @ t
    th = np.radians(np.linspace(-89.5, 89.5, 2001))
    si, ci = F.tilted(sin_i, np.sqrt(1 - sin_i ** 2), 0, p.scale_tilt)
    M = F.longitudinal(si, ci, np.sin(th), np.cos(th), F.variances(p.longitudinal_roughness)[0])
    # the peak of the finite-width lobe sits slightly off the cone (I_0 prefactor): < 0.01 rad
    assert abs(th[np.argmax(M)] - (-np.arcsin(sin_i) + 2 * np.radians(5))) < 1e-2
    A = F.attenuation(sin_i, np.sqrt(1 - sin_i ** 2), 0.0, p)
    assert A[0][0] == A[0][2] and A[2][0] / A[2][2] > 3                   # R white, TRT red
    clear = F.HairParams(0, 0, 0.3, 0.3)
    assert F.scatter(wi, -wi, t, 0.0, clear).sum() > \
        3 * F.scatter(wi, unit([0, 1, 0.3]), t, 0.0, clear).sum()
    dark = F.albedo(wi, t, 0.3, F.HairParams(4.0, 0.2)).sum()
    light = F.albedo(wi, t, 0.3, F.HairParams(0.2, 0.2)).sum()
    assert dark < light


def binned_pdf(d, t, h, params, nz=24, nphi=48, sub=8):
    """Probability of each (sin theta, phi) bin of the fibre frame, by a sub-grid midpoint
    rule."""
    n = nz * sub
    x, y = F.frame(t)
    z = (np.arange(n) + 0.5) / n * 2 - 1
    ph = (np.arange(nphi * sub) + 0.5) / (nphi * sub) * 2 * np.pi - np.pi
    Z, P = np.meshgrid(z, ph, indexing="ij")
    c = np.sqrt(1 - Z ** 2)
    w = (c * np.cos(P))[..., None] * x + (c * np.sin(P))[..., None] * y + Z[..., None] * t
    dw = (2 / n) * (2 * np.pi / (nphi * sub))
    return (F.pdf(d, w, t, h, params) * dw).reshape(nz, sub, nphi, sub).sum((1, 3))


def histogram(w, t, nz=24, nphi=48):
    x, y = F.frame(t)
    z = np.clip(w @ t, -1, 1 - 1e-12)
    phi = np.arctan2(w @ y, w @ x)
    iz = np.minimum(((z + 1) / 2 * nz).astype(int), nz - 1)
    ip = np.minimum(((phi + np.pi) / (2 * np.pi) * nphi).astype(int), nphi - 1)
    return np.bincount(iz * nphi + ip, minlength=nz * nphi).reshape(nz, nphi)


def chi2_pvalue(counts, prob):
    """Pearson chi^2 with bins of expected count < 5 pooled (as Mitsuba's chi2 test)."""
    n = counts.sum()
    exp = prob.ravel() * n
    obs = counts.ravel().astype(np.float64)
    low = exp < 5
    e = np.append(exp[~low], exp[low].sum())
    o = np.append(obs[~low], obs[low].sum())
    keep = e > 0
    assert np.all(o[~keep] == 0)
    chi2 = np.sum((o[keep] - e[keep]) ** 2 / e[keep])
    return stats.chi2.sf(chi2, keep.sum() - 1)


@pytest.mark.parametrize("params", [CLEAR[0], CLEAR[1], PIGMENTED[1]])
def test_numpy_sampling_is_exact(params):
    rng = np.random.default_rng(3)
    n = 150_000
    d, t = DIRS[0]
    h = 0.35
    w, weight, pd = F.sample(np.tile(d, (n, 1)), np.tile(t, (n, 1)), np.full(n, h),
                             rng.random((4, n)), params)
    assert np.allclose(np.linalg.norm(w, axis=1), 1)
    assert chi2_pvalue(histogram(w, t), binned_pdf(d, t, h, params)) > 1e-3
    val = F.scatter(d, w, t, h, params)
    assert np.allclose(weight, val / F.pdf(d, w, t, h, params)[:, None], rtol=1e-12)
    assert np.allclose(weight.mean(0), F.albedo(d, t, h, params), rtol=0.01)
    # a sampler that forgets the cuticle tilt fails the same test
    if params.scale_tilt >= 4:
        import dataclasses
        wrong = dataclasses.replace(params, scale_tilt=0.0)
        w2, _, _ = F.sample(np.tile(d, (n, 1)), np.tile(t, (n, 1)), np.full(n, h),
                            rng.random((4, n)), wrong)
        assert chi2_pvalue(histogram(w2, t), binned_pdf(d, t, h, params)) < 1e-6


# ---------------------------------------------------------------------------- Dr.Jit twin

ALL = CLEAR + PIGMENTED + [F.HairParams(0.3, 0.1, 0.03, 0.05), F.HairParams(6.0, 2.0, 1.0, 1.0)]


@pytest.mark.parametrize("params", ALL)
def test_drjit_matches_model_on_random_directions(params):
    """Golden agreement: float32 inputs fed to both; relative error < 3e-4 on values above 1e-3
    of the largest (a thin lobe, k = 1/v in the thousands, amplifies float32 rounding of the
    angles; typical error 1e-5)."""
    rng = np.random.default_rng(11)
    n = 20000
    d, w, t = (unit(rng.normal(size=(n, 3))).astype(np.float32) for _ in range(3))
    w[: n // 4] = unit(-d[: n // 4] + rng.normal(size=(n // 4, 3)) * 0.05)   # near back-scatter
    w[n // 4: n // 2] = unit(d[n // 4: n // 2] + rng.normal(size=(n // 4, 3)) * 0.05)
    w = w.astype(np.float32)
    h = rng.uniform(-1, 1, n).astype(np.float32)
    L = HairLobes(params)
    args = (V(d), V(w), V(t), mi.Float(h))
    d64, w64, t64, h64 = (a.astype(np.float64) for a in (d, w, t, h))
    for got, ref in ((np.array(L.eval(*args)).T, F.scatter(d64, w64, t64, h64, params)),
                     (np.array(L.pdf(*args)), F.pdf(d64, w64, t64, h64, params)),
                     (np.array(L.albedo(V(d), V(t), mi.Float(h))).T,
                      F.albedo(d64, t64, h64, params))):
        assert np.all(np.isfinite(got))
        floor = 1e-3 * np.abs(ref).max()
        err = np.abs(got - ref) / np.maximum(np.abs(ref), floor)
        assert err.max() < 3e-4, (err.max(), np.median(err))


@pytest.mark.parametrize("params", [CLEAR[1], PIGMENTED[0]])
def test_drjit_sampling_exact_and_weight_is_eval_over_pdf(params):
    rng = np.random.default_rng(5)
    n = 150_000
    d, t = DIRS[0]
    h = -0.55
    u = rng.random((4, n)).astype(np.float32)
    L = HairLobes(params)
    dd, tt, hh = V(np.tile(d, (n, 1))), V(np.tile(t, (n, 1))), mi.Float(np.full(n, h, np.float32))
    w, weight, pd = L.sample(dd, tt, hh, *[mi.Float(x) for x in u])
    wn = np.array(w).T
    weight = np.array(weight).T
    assert np.all(np.isfinite(weight)) and np.allclose(np.linalg.norm(wn, axis=1), 1, atol=1e-5)
    assert chi2_pvalue(histogram(wn.astype(np.float64), t), binned_pdf(d, t, h, params)) > 1e-3
    # the weight is eval / pdf: of the twin itself and of the float64 model
    val, pdf = L.eval_pdf(dd, w, tt, hh)
    assert np.allclose(weight, np.array(val).T / np.array(pdf)[:, None], rtol=1e-5)
    ref = F.scatter(d, wn.astype(np.float64), t, h, params) / \
        F.pdf(d, wn.astype(np.float64), t, h, params)[:, None]
    assert np.percentile(np.abs(weight / ref - 1), 99.9) < 1e-4
    assert np.allclose(weight.mean(0), F.albedo(d, t, h, params), rtol=0.01)
    # the same uniforms give the model's directions
    wm, _, _ = F.sample(np.tile(d, (n, 1)), np.tile(t, (n, 1)), np.full(n, h),
                        u.astype(np.float64), params)
    assert np.percentile(np.linalg.norm(wn - wm, axis=1), 99) < 1e-4


def test_drjit_energy_by_quadrature():
    """int S dw = 1 without pigment, for the twin too (float32 values, float64 sums)."""
    cases = [(d, t, h) for d, t in DIRS for h in (-0.6, 0.2, 0.99)]
    grids = [sphere_grid(t) for _, t, _ in cases]
    k = grids[0][0].reshape(-1, 3).shape[0]
    w = np.concatenate([g[0].reshape(-1, 3) for g in grids])
    dw = np.stack([g[1].ravel() for g in grids])
    d = np.repeat([c[0] for c in cases], k, axis=0)
    t = np.repeat([c[1] for c in cases], k, axis=0)
    h = mi.Float(np.repeat([c[2] for c in cases], k).astype(np.float32))
    for params in (CLEAR[0], CLEAR[2]):
        S = np.array(HairLobes(params).eval(V(d), V(w), V(t), h)).T.astype(np.float64)
        integral = np.sum(S.reshape(len(cases), k, 3) * dw[..., None], axis=1)
        assert np.allclose(integral, 1.0, atol=2e-5), integral


def test_drjit_finite_at_the_edges():
    """Directions along the strand, grazing offsets h = +-1, extreme roughness and pigment."""
    t = np.array([0, 0, 1.0])
    dirs = [-t, t, unit([1, 0, 0]), unit([1, 0, 1e-7]), unit([0.3, 0.2, -0.9])]
    hs = (-1.0, 0.0, 1.0 - 2 ** -24, 1.0)
    us = (0.0, 1 - 2 ** -24, 0.5)
    combos = np.array([(i, j, k, m) for i in range(5) for j in range(5) for k in range(4)
                       for m in range(3)])
    n = len(combos)
    d = np.array(dirs)[combos[:, 0]]
    w = np.array(dirs)[combos[:, 1]]
    h = mi.Float(np.array(hs, np.float32)[combos[:, 2]])
    u = mi.Float(np.array(us, np.float32)[combos[:, 3]])
    tt = V(np.tile(t, (n, 1)))
    for params in (F.HairParams(0, 0, 0.01, 0.01), F.HairParams(20, 20, 1, 1),
                   F.HairParams(1.3, 0.2, 0.3, 0.3, scale_tilt=20)):
        L = HairLobes(params)
        val, pd = L.eval_pdf(V(d), V(w), tt, h)
        ws, wt, pds = L.sample(V(d), tt, h, u, u, u, u)
        for a in (val, pd, ws, wt, pds):
            assert np.all(np.isfinite(np.array(a))), params


def test_editing_parameters_does_not_recompile():
    L = HairLobes(F.HairParams(1.0, 0.2))
    d, w, t = V(unit([[1, 0, 0.2]])), V(unit([[-1, 0.1, 0.3]])), V([[0, 0, 1.0]])
    a = np.array(L.eval(d, w, t, mi.Float(0.3)))
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history()
    L.set(F.HairParams(2.0, 0.5, 0.4, 0.2, scale_tilt=3))
    b = np.array(L.eval(d, w, t, mi.Float(0.3)))
    hist = dr.kernel_history()
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert not np.allclose(a, b)
    assert all(k.get("cache_hit", True) for k in hist if k["type"] == dr.KernelType.JIT)


# ---------------------------------------------------------------------------- in the renderer

def test_lit_integrator_renders_the_far_field_hair_phase():
    """An optically thin strand seen head-on, lit by a sun: the pixel is (1 - e^-tau) E times
    the far-field fibre phase E_h[S(light -> eye)] (the event's h is uniform), within noise."""
    from mi_shellnoise.camera import Camera
    from mi_shellnoise.model.gaussian import GaussianSet
    from mi_shellnoise.mitsuba.render import render
    params = F.HairParams(0.6, 0.3, 0.35, 0.4)
    ax = unit([1.0, 0.4, 0.0])
    frame = np.stack([ax, unit(np.cross([0, 0, 1.0], ax)), [0, 0, 1.0]], 1)
    mass = 1e-3
    gs = GaussianSet([[0, 0, 0]], [frame], [[0.5, 0.06, 0.06]], [mass], [[1, 1, 1]])
    tau = mass / (2 * np.pi * 0.5 * 0.06)
    cam = Camera(origin=(0, 0, 3), target=(0, 0, 0), resolution=(3, 3), fov_y_deg=0.05)
    d_light = unit([0.3, -0.5, -0.8])
    integ = mi.load_dict({"type": "shellnoise_lit", "albedo": mi.ScalarColor3f(1, 1, 1),
                          "phase": "hair", **{k: float(getattr(params, k)) for k in F.KEYS}})
    integ.set_gaussians(gs)
    sun = {"sun": {"type": "directional", "direction": d_light.tolist(),
                   "irradiance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}}}
    img = render(integ, cam, spp=8192, seed=1, extra=sun)
    # wi: towards the camera, wo: towards the sun
    want = -np.expm1(-tau) * F.far_field(np.array([0, 0, 1.0]), -d_light, ax, params)
    got = img.reshape(-1, 3).mean(0)
    assert np.all(np.isfinite(img))
    assert np.allclose(got, want, rtol=0.03), (got, want)


def test_phase_maps_the_bsdf_convention_and_samples_the_adjoint():
    """Phase('hair').eval(d, w) = S(wi = w, wo = -d); sample(d) draws w given wi = -d with
    weight eval(-w, -d) / pdf(d, w) (what a path from the camera needs: not reciprocal)."""
    params = F.HairParams(1.0, 0.4, 0.25, 0.35, scale_tilt=6)
    ph = Phase("hair", hair=params)
    rng = np.random.default_rng(8)
    n = 4000
    d, w, t = (unit(rng.normal(size=(n, 3))) for _ in range(3))
    h = rng.uniform(-1, 1, n)
    got = np.array(ph.eval(V(d), V(w), V(t), mi.Float(h.astype(np.float32)))).T
    ref = F.scatter(w, -d, t, h, params)
    assert np.allclose(got, ref, rtol=3e-4, atol=1e-4 * ref.max())
    assert not np.allclose(ref, F.scatter(-d, w, t, h, params), rtol=1e-2)   # not reciprocal
    u = [mi.Float(x) for x in rng.random((4, n)).astype(np.float32)]
    ws, wgt, pdf = ph.sample(V(d), u[0], u[1], V(t), u[2], u[3], mi.Float(h.astype(np.float32)))
    adj = np.array(ph.eval(-ws, V(-d), V(t), mi.Float(h.astype(np.float32)))).T
    pd = np.array(ph.pdf(V(d), ws, V(t), mi.Float(h.astype(np.float32))))
    assert np.allclose(np.array(pdf), pd, rtol=1e-5)
    assert np.allclose(np.array(wgt).T, adj / pd[:, None], rtol=1e-4)


def test_phase_object_and_scene_keys():
    from mi_shellnoise import scene
    ph = Phase.from_scene({"type": "hair", "melanin": 1.0, "redness": 0.25,
                           "longitudinal_roughness": 0.2})
    assert ph.needs_axis and ph.needs_offset and ph.dims == 4
    assert np.isclose(ph.hair.eumelanin, 0.75) and np.isclose(ph.hair.pheomelanin, 0.25)
    props = mi.Properties()
    for k, v in ph.props().items():
        props[k] = v
    assert Phase.from_props(props).hair == ph.hair
    src = open(scene.example_scene("fur_bunny")).read()
    ok = scene.loads(src + '\n[material]\nalbedo = 1\nphase = {type = "hair", eumelanin = 0.4}\n')
    assert Phase.from_scene(ok.material.phase).hair.eumelanin == 0.4
    for bad, key in (('{type = "hair", eumelanin = -1}', "material.phase.eumelanin"),
                     ('{type = "hair", melanni = 1}', "material.phase.melanni"),
                     ('{type = "hair", longitudinal_roughness = 2}',
                      "material.phase.longitudinal_roughness"),
                     ('{type = "hair", melanin = 1, pheomelanin = 1}',
                      "material.phase.pheomelanin"),
                     ('{type = "hair", eta = "glass"}', "material.phase.eta")):
        with pytest.raises(scene.SceneError, match=key.replace(".", r"\.")) as e:
            scene.loads(src + f"\n[material]\nalbedo = 1\nphase = {bad}\n", "f.toml")
        assert "\n" not in str(e.value) and str(e.value).startswith("f.toml: ")
