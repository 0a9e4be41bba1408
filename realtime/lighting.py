"""Realtime lighting of a production shot: lit Gaussians, opaque surfaces, shadow maps.

A scene with emitters or surfaces (``[[light]]``, ``[environment]``, ``[body]``,
``[[object]]``: ``mi_shellnoise.shot``) is rendered in four steps, the same for every method:

1. Shadow maps, per shadowed light (the first ``MAX_LIGHT_SHADOWS`` lights, then up to
   ``MAX_ENV_SHADOWS`` directions of the environment, tiles of one atlas): an opacity shadow map
   of the noise (Kim and Neumann 2001; ``layers`` planes across the casters' depth range in
   the light's orthographic frame, each texel holding the closed-form optical depth of the
   texel-filtered noise along its light ray up to each plane: shaders/osm.vert/.frag) and a
   depth map of the surfaces.
2. Per-Gaussian shading (shaders/shade.comp): each Gaussian's colour c_i becomes the radiance
   it scatters towards the camera, albedo c_i [sum_l E_l p V_l + A] evaluated at its mean,
   with the material's phase (isotropic, Henyey-Greenstein, fibre along the Gaussian's long
   axis), the shadow maps and the environment's order-2 spherical harmonics through the
   phase (A, unshadowed). The lit copy replaces the Gaussian buffer for the frame, so the
   methods composite lit Gaussians with their own shaders unchanged.
3. Surfaces (shaders/surface.vert/.frag): rasterized with depth, diffuse rho / pi times the
   shadowed irradiance plus the environment's SH irradiance; the environment (or the
   background) where no surface is hit. The per-pixel distance to the surface clips every
   noise ray (common.glsl ``clip_tmax``): splats behind the body are hidden, kernels crossing
   it count up to it.
4. The method renders the noise over black; the renderer composites it over step 3:
   rgb + (1 - alpha) L_surface.

Approximations, each measured by the validation suite against the lit reference: multiple
scattering between Gaussians by the dual scattering approximation on the opacity maps
(``multiple``, default on; shaders/shade.comp; off: single scattering only); lighting constant over each
Gaussian (evaluated at its mean); shadows quantised to the map's texels and layers; area lights
as point lights at their centroid (cosine falloff); surfaces diffuse (a plastic or conductor
BSDF is drawn with its diffuse reflectance). The environment's occlusion: ``env_shadows = K``
(default ``ENV_SHADOWS``, 6; 0 leaves the environment unshadowed) scales its SH terms by the
fraction of K directions' light (weighted by the phase or the cosine and the radiance) that
their shadow maps let through; on surfaces each direction stands for its cone (soft shadows).
"""
from __future__ import annotations

import numpy as np

from . import context

MAX_LIGHTS = 4
MAX_LIGHT_SHADOWS = 2   # lights with shadow maps (the first ones)
MAX_ENV_SHADOWS = 8     # environment directions with shadow maps
# Default environment occlusion directions (a scene with an environment): the largest lighting
# term on the lit validation cases, so on by default (docs/PRODUCTION.md has the figures)
ENV_SHADOWS = 6
MAX_SHADOWED = MAX_LIGHT_SHADOWS + MAX_ENV_SHADOWS   # shadow map tiles (lighting.glsl)
PHASES = {"isotropic": 0, "hg": 1, "fibre": 2, "hair": 3}
_HAIR_TABLES: dict = {}
HAIR_LUT = 32          # samples per axis of the hair phase table (sin theta_i, sin theta_o, dphi)
TYPES = {"directional": 0, "point": 1, "spot": 2, "area": 3}
SHADOW_LAYERS = (4, 8, 12, 16)
CLIP_SUB = 4           # sub-pixels per pixel side of the surface-plane map (noise clipping)


def sh9(environment, n: int = 4096) -> np.ndarray:
    """Order-2 real SH coefficients (9, 3) of the environment's radiance (Fibonacci sphere
    quadrature, n directions: exact for a constant; |error| ~ 1/n for smooth maps)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5 ** 0.5) * i
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    d = np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)
    L = environment.eval(d)
    return (sh_basis(d).T @ L) * (4.0 * np.pi / n)


def sh_basis(d) -> np.ndarray:
    """(N, 9) real SH basis at unit directions d, in shaders/lighting.glsl's order."""
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    return np.stack([np.full_like(x, 0.282095), 0.488603 * y, 0.488603 * z, 0.488603 * x,
                     1.092548 * x * y, 1.092548 * y * z, 0.315392 * (3 * z * z - 1),
                     1.092548 * x * z, 0.546274 * (x * x - y * y)], 1)


def _frame(d):
    d = np.asarray(d, float) / np.linalg.norm(d)
    a = np.array([0.0, 1.0, 0.0]) if abs(d[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    r = np.cross(a, d)
    r /= np.linalg.norm(r)
    return r, np.cross(d, r), d


def _box_corners(lo, hi):
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                     for z in (lo[2], hi[2])], float)


class Lighting:
    """The lights, environment, material and surfaces of a scene, prepared for the GPU.

    ``layers`` (4..16) and ``size`` (texels per side; default: twice the camera's larger side,
    128 to 1024, so a texel is about half a pixel where light and view agree) are the shadow
    maps' resolution;
    ``shadows=False`` turns shadow maps off (every light unshadowed)."""

    def __init__(self, scene, layers: int = 16, size: int | None = None, shadows: bool = True,
                 deep: bool = True, env_shadows: int = ENV_SHADOWS, multiple: bool = True):
        if layers not in SHADOW_LAYERS:
            raise ValueError(f"shadow layers: expected one of {SHADOW_LAYERS}, got {layers!r}")
        if size is not None and not (16 <= int(size) <= 4096):
            raise ValueError(f"shadow map size: expected 16 to 4096 texels, got {size!r}")
        self.fixed_size = None if size is None else int(size)
        self.size = self.fixed_size or 512
        self.layers, self.shadows = int(layers), bool(shadows)
        self.deep = bool(deep)          # deep opacity maps (layers from each texel's first hit)
        if not (0 <= int(env_shadows) <= MAX_ENV_SHADOWS):
            raise ValueError(f"environment shadows: expected 0 to {MAX_ENV_SHADOWS} directions, "
                             f"got {env_shadows!r}")
        self.env_shadows = int(env_shadows)
        self.multiple = bool(multiple)  # dual scattering (shade.comp)
        self.scene = scene
        self.lights = list(getattr(scene, "lights", []) or [])[:MAX_LIGHTS]
        self.environment = getattr(scene, "environment", None)
        self.surfaces = list(scene.surfaces()) if hasattr(scene, "surfaces") else []
        mat = scene.material
        self.albedo = tuple(float(a) for a in mat.albedo)
        ph = mat.phase if isinstance(mat.phase, dict) else {"type": str(mat.phase)}
        kind = ph.get("type", "isotropic")
        if kind not in PHASES:
            raise ValueError(f"phase {kind!r}: the realtime lighting knows {', '.join(PHASES)}")
        self.phase = (PHASES[kind], float(ph.get("g", 0.0)),
                      float(ph.get("beta", ph.get("width", 0.3))))
        self.hair = None
        if kind == "hair":
            from mi_shellnoise.model import fibre
            self.hair = fibre.HairParams.from_dict({k: v for k, v in ph.items() if k != "type"})
        self._hair_tex = None
        self.sh = sh9(self.environment) if self.environment is not None else np.zeros((9, 3))
        # the reference's rule (mitsuba/path_integrator.choose_kernel, the medium's
        # ``emission`` default): the noise emits its colours c_i (Eq. 5) when the scene has no
        # emitter, else it only scatters; surfaces are then unlit (black) occluders
        self.emission = 0.0 if self.emitters else 1.0
        self._surf_vbo = None
        self._env_cache = None
        self._maps: dict = {}           # shadow map textures per (context, light, size, layers)

    @property
    def active(self) -> bool:
        return bool(self.lights) or self.environment is not None or bool(self.surfaces)

    # ------------------------------------------------------------------ uniforms
    def light_uniforms(self, anchor=(0.0, 0.0, 0.0)) -> dict:
        """The lights, environment and material as uniforms; positions relative to ``anchor``
        (the renderer's GPU frame)."""
        n = len(self.lights)
        anchor = np.asarray(anchor, np.float64)
        ty, rgb = np.zeros(MAX_LIGHTS, np.int32), np.zeros((MAX_LIGHTS, 3), np.float32)
        a, b = np.zeros((MAX_LIGHTS, 4), np.float32), np.zeros((MAX_LIGHTS, 4), np.float32)
        for i, L in enumerate(self.lights):
            ty[i] = TYPES[L.type]
            if L.type == "directional":
                d = np.asarray(L.direction, float)
                a[i, :3] = d / np.linalg.norm(d)
                rgb[i] = L.irradiance
            elif L.type in ("point", "spot"):
                a[i, :3] = np.asarray(L.position, np.float64) - anchor
                rgb[i] = L.irradiance
                if L.type == "spot":
                    d = np.asarray(L.direction, float)
                    b[i, :3] = d / np.linalg.norm(d)
                    cut = float(L.cutoff_angle)
                    beam = float(L.beam_width if L.beam_width is not None else 0.75 * cut)
                    b[i, 3], a[i, 3] = np.cos(np.radians(cut)), np.cos(np.radians(beam))
            else:                                     # area: a point light at its centroid
                v, f, _ = L.surface.mesh()
                tri = v[f]
                cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
                area = 0.5 * np.linalg.norm(cr, axis=1)
                a[i, :3] = (tri.mean(1) * area[:, None]).sum(0) / max(area.sum(), 1e-30) - anchor
                nrm = cr.sum(0)
                b[i, :3] = nrm / max(np.linalg.norm(nrm), 1e-30)
                rgb[i] = np.asarray(L.radiance, float) * area.sum()
        return {"sm_deep": self.deep, "n_lights": n, "light_type": ty, "light_rgb": rgb, "light_a": a, "light_b": b,
                "sh_env": self.sh.astype(np.float32), "has_env": self.environment is not None,
                "phase_kind": self.phase[0], "phase_g": self.phase[1],
                "phase_beta": self.phase[2], "albedo": self.albedo,
                "emission": self.emission, "multiple": self.multiple}

    @property
    def emitters(self) -> bool:
        """Lights or an environment. Without them (surfaces only) the noise is rendered as
        the reference's ``ea`` renders it: emission-absorption, the surfaces occluding it,
        unlit (black)."""
        return bool(self.lights) or self.environment is not None

    # ------------------------------------------------------------------ surfaces
    def surface_vbo(self, ctx, anchor=(0.0, 0.0, 0.0)):
        """Non-indexed triangles (position relative to ``anchor``, normal, reflectance) of
        every visible surface."""
        anchor = tuple(float(a) for a in anchor)
        if self._surf_vbo is not None and self._surf_vbo[2] != anchor:
            self._surf_vbo[0].release()
            self._surf_vbo = None
        if self._surf_vbo is None and self.surfaces:
            parts = []
            for s in self.surfaces:
                v, f, n = s.mesh()
                tri = v[f] - np.asarray(anchor)
                if n is None:
                    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
                    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-30)
                    nt = np.repeat(fn[:, None], 3, 1)
                else:
                    nt = n[f]
                rho = np.asarray(s.bsdf.reflectance if s.bsdf else (0.5, 0.5, 0.5), float)
                parts.append(np.concatenate([tri, nt, np.broadcast_to(rho, tri.shape)], 2)
                             .reshape(-1, 9))
            data = np.concatenate(parts).astype(np.float32)
            self._surf_vbo = (ctx.buffer(data.tobytes()), len(data), anchor)
        return self._surf_vbo

    def surface_bounds(self, casters_only=False, anchor=(0.0, 0.0, 0.0)):
        """(lo, hi) of the surfaces relative to ``anchor``; ``casters_only`` leaves out planes
        (a floor shadows nothing above it, and its size would waste the shadow map)."""
        bs = [s.bounds() for s in self.surfaces
              if not (casters_only and np.ptp(s.vertices, 0).min() < 1e-9)]
        if not bs:
            return None
        a = np.asarray(anchor, np.float64)
        return np.min([b[0] for b in bs], 0) - a, np.max([b[1] for b in bs], 0) - a

    # ------------------------------------------------------------------ shadow maps
    def env_directions(self, own=False):
        """Up to ``env_shadows`` directions towards the environment (a spherical Fibonacci
        set) and its SH radiance's luminance from each: the occlusion of the environment is
        estimated from their shadow maps. ``own``: the directions a Gaussian's own attenuation
        of the environment is averaged over (those, else ``ENV_SHADOWS`` unshadowed ones)."""
        k = self.env_shadows if (self.environment is not None and self.shadows) else 0
        if own and k == 0 and self.environment is not None:
            k = ENV_SHADOWS
        if k == 0:
            return np.zeros((0, 3)), np.zeros(0)
        i = np.arange(k) + 0.5
        z = 1.0 - 2.0 * i / k
        phi = np.pi * (1.0 + 5 ** 0.5) * i
        rr = np.sqrt(np.maximum(0.0, 1.0 - z * z))
        d = np.stack([rr * np.cos(phi), z, rr * np.sin(phi)], 1)       # y up first
        L = np.maximum(sh_basis(d) @ self.sh, 0.0)
        return d, L @ np.array([0.2126, 0.7152, 0.0722])

    def shadow_frames(self, noise_bounds, anchor=(0.0, 0.0, 0.0)):
        """Per shadow-map tile (the first ``MAX_LIGHT_SHADOWS`` lights, then the environment
        directions): its orthographic frame over the casters (noise + non-plane surfaces; a
        plane's depth is kept in the surface depth range), as uniforms; everything relative
        to ``anchor`` (``noise_bounds`` already are)."""
        lo, hi = [np.asarray(b, float) for b in noise_bounds]
        anchor = np.asarray(anchor, np.float64)
        sb = self.surface_bounds(casters_only=True, anchor=anchor)
        if sb is not None:
            lo, hi = np.minimum(lo, sb[0]), np.maximum(hi, sb[1])
        corners = _box_corners(lo, hi)
        ab = self.surface_bounds(anchor=anchor)
        everything = corners if ab is None else np.concatenate([corners, _box_corners(*ab)])
        dirs = []
        for L in self.lights[:MAX_LIGHT_SHADOWS] if self.shadows else []:
            if L.type == "directional":
                dirs.append(np.asarray(L.direction, float))
            else:                                   # towards the casters' centre (approximate)
                src = np.asarray(L.position if L.type != "area" else
                                 L.surface.vertices.mean(0), float) - anchor
                dirs.append(0.5 * (lo + hi) - src)
        dirs += [-w for w in self.env_directions()[0]]
        frames = []
        for d in dirs:
            r, u, d = _frame(d)
            pr, pu, pd = corners @ r, corners @ u, corners @ d
            pad = 0.02 * max(np.ptp(pr), np.ptp(pu), 1e-9)
            box = (pr.min() - pad, pu.min() - pad, pr.max() + pad, pu.max() + pad)
            texel = max(box[2] - box[0], box[3] - box[1]) / self.size
            s0, s1 = pd.min() - texel, pd.max() + texel
            dz = (s1 - s0) / self.layers
            if self.deep:             # layers of the noise's own depth span after the first hit
                dz = min(self.span, s1 - s0) / (self.layers - 1)
            ed = everything @ d
            frames.append({"r": r, "u": u, "d": d, "box": box, "texel": texel,
                           "s_start": s0, "dz": dz, "s_lo": min(s0, ed.min() - texel),
                           "s_hi": max(s1, ed.max() + texel)})
        return frames

    def frame_uniforms(self, frames) -> dict:
        n = MAX_SHADOWED
        dirs, lum = self.env_directions()
        n_light = len(frames) - len(dirs)
        out = {"n_shadowed": n_light, "n_env": len(dirs), "n_tiles": max(len(frames), 1),
               "sm_r": np.zeros((n, 3), np.float32), "sm_u": np.zeros((n, 3), np.float32),
               "sm_d": np.zeros((n, 3), np.float32), "sm_box": np.zeros((n, 4), np.float32),
               "sm_depth": np.zeros((n, 4), np.float32), "sm_surf": np.zeros((n, 2), np.float32),
               "sm_sigma": np.zeros(n, np.float32),
               "env_dir": np.zeros((8, 3), np.float32), "env_lum": np.zeros(8, np.float32)}
        own, own_lum = self.env_directions(own=True)
        out["env_dir"][:len(own)], out["env_lum"][:len(own)] = own, own_lum
        out["n_env_own"] = len(own)
        # each direction stands for a cone of 4 pi / K sr: cos(half-angle) = 1 - 2 / K
        c = 1.0 - 2.0 / max(len(dirs), 2)
        out["env_cone_tan"] = float(np.sqrt(max(1.0 - c * c, 0.0)) / max(c, 1e-3))
        for i, f in enumerate(frames):
            u0, v0, u1, v1 = f["box"]
            out["sm_r"][i], out["sm_u"][i], out["sm_d"][i] = f["r"], f["u"], f["d"]
            out["sm_box"][i] = (u0, v0, 1.0 / (u1 - u0), 1.0 / (v1 - v0))
            # depth bias: 1.5 texels of slope plus float32 slack, in normalised depth units
            bias = 1.5 * f["texel"] / (f["s_hi"] - f["s_lo"]) + 1e-5
            out["sm_depth"][i] = (f["s_start"], f["dz"], self.layers, bias)
            out["sm_surf"][i] = (f["s_lo"], 1.0 / (f["s_hi"] - f["s_lo"]))
            out["sm_sigma"][i] = f["texel"] * (1.0 / 12.0) ** 0.5   # the osm pass's filter
        return out

    def hair_table(self, n: int = HAIR_LUT):
        """The hair phase (model/fibre.py's far field, averaged over the offset h) tabulated on
        (sin theta_i, sin theta_o, dphi in [0, pi]) at cell centres: (n, n, n, 3) per
        steradian, and the strand's albedo a(sin theta_i) = int S dw_o (n, 3) from the same
        table (the environment term). The model is evaluated here, once: the shader only
        interpolates it."""
        from mi_shellnoise.model import fibre
        u = (np.arange(n) + 0.5) / n
        si, so, dphi = 2 * u - 1, 2 * u - 1, np.pi * u
        SI, SO, DP = np.meshgrid(si, so, dphi, indexing="ij")
        ci, co = np.sqrt(1 - SI ** 2), np.sqrt(1 - SO ** 2)
        t = np.array([0.0, 0.0, 1.0])
        x, y = fibre.frame(t)
        wi = ci[..., None] * x + SI[..., None] * t
        wo = co[..., None] * (np.cos(DP)[..., None] * x + np.sin(DP)[..., None] * y) + SO[..., None] * t
        S = fibre.far_field(wi.reshape(-1, 3), wo.reshape(-1, 3), np.broadcast_to(t, (n ** 3, 3)),
                            self.hair, nodes=32).reshape(n, n, n, 3)
        # dw_o = d(sin theta_o) d(phi_o); dphi in [0, pi] holds half of the symmetric circle
        a = S.sum((1, 2)) * (2.0 / n) * (np.pi / n) * 2.0
        return S, a

    def hair_albedos(self, n: int = HAIR_LUT):
        """A strand's forward- and back-scattering albedos (a_f, a_b), rgb, for the dual
        scattering (shade.comp): the far field integrated over the azimuths beyond and within
        pi / 2 of the incident direction's continuation, averaged over inclinations."""
        S = self._hair_table()[0]
        w = (2.0 / n) * (np.pi / n) * 2.0
        af = S[:, :, n // 2:].sum((1, 2)).mean(0) * w
        ab = S[:, :, :n // 2].sum((1, 2)).mean(0) * w
        return af, ab

    def _hair_table(self):
        key = tuple(sorted(vars(self.hair).items()))
        if key not in _HAIR_TABLES:            # 2-3 s of numpy: once per hair per process
            _HAIR_TABLES.clear()
            _HAIR_TABLES[key] = self.hair_table()
        return _HAIR_TABLES[key]

    def _bind_hair(self, ctx):
        """The hair table as a 3D texture at unit 0 and its albedo as a 2D one at unit 1 (the
        shading pass is a compute shader: the fragment passes' units 0-2 are free there)."""
        import moderngl
        if self._hair_tex is None:
            S, a = self._hair_table()
            n = S.shape[0]
            lut = np.zeros((n, n, n, 4), np.float32)
            lut[..., :3] = np.transpose(S, (2, 1, 0, 3))     # texture (x, y, z) = (si, so, dphi)
            t3 = ctx.texture3d((n, n, n), 4, lut.tobytes(), dtype="f4")
            alb = np.zeros((1, n, 4), np.float32)
            alb[0, :, :3] = a
            t1 = ctx.texture((n, 1), 4, alb.tobytes(), dtype="f4")
            for t in (t3, t1):
                t.filter = (moderngl.LINEAR, moderngl.LINEAR)
                t.repeat_x = t.repeat_y = False
            t3.repeat_z = False
            self._hair_tex = (t3, t1)
        self._hair_tex[0].use(location=0)
        self._hair_tex[1].use(location=1)

    def memory(self) -> dict:
        """Bytes of the shadow map atlases and the surface vertices."""
        out = {}
        for (_, n, size, layers), (texs, _, _) in self._maps.items():
            out["shadow_maps"] = n * size * size * (16 * len(texs) + 4 + 4)
        if self._surf_vbo is not None:
            out["surfaces"] = self._surf_vbo[0].size
        return out

    # ------------------------------------------------------------------ GPU passes
    def prepare(self, r, timer):
        """Steps 1-3 for renderer ``r``'s camera: shadow maps, the lit Gaussian buffer (made
        ``r.gauss_buffer`` for the frame), the surfaces. Returns the (H, W, 3) radiance behind
        the noise; binds the per-pixel clip distance for the noise passes."""
        ctx = r.ctx
        self.size = self.fixed_size or int(np.clip(2 * max(r.camera.width, r.camera.height), 128, 1024))
        self.span = self.depth_span(r)
        frames = self.shadow_frames(r.bounds, r.anchor)
        self.uniforms = {**self.light_uniforms(r.anchor), **self.frame_uniforms(frames)}
        atlas = self._atlas(r, max(len(frames), 1))
        self._clear(r, atlas)
        for i, f in enumerate(frames):
            timer.run(f"shadow_{i}", lambda f=f, i=i: self._shadow_pass(r, f, i, atlas))
        self._bind_maps(atlas)
        timer.run("shade", lambda: self._shade(r))
        return timer.run("surfaces", lambda: self._surfaces(r))

    def depth_span(self, r) -> float:
        """Depth a deep opacity map resolves after the first hit: 4 r_c times the 90th
        percentile of the Gaussians' largest standard deviation (a kernel and what lies
        just under it; deeper noise shares the last, open layer)."""
        key = (id(r.buffers.get("gaussians")), r.n_gaussians)
        if getattr(self, "_span_key", None) != key:
            from .gaussians import unpack_means
            n = r.n_gaussians
            rec = np.frombuffer(r.buffers["gaussians"].read(n * 80), np.float32) if n else None
            rad = unpack_means(rec)[1] if n else np.ones(1)
            self._span, self._span_key = float(4.0 * r.truncation * np.quantile(rad, 0.9)), key
        return max(self._span, 1e-9)

    def _osm_tex(self):
        return -(-self.layers // 4)

    def _atlas(self, r, n):
        """The shadow map atlases for n tiles of size x size: OSM layer textures (RGBA32F, 4
        layers each), the first-hit depths (R32F) and the surface depths."""
        import moderngl
        ctx = r.ctx
        key = (id(ctx), n, self.size, self.layers)
        if key not in self._maps:
            self._maps.clear()                     # one atlas at a time
            size = (n * self.size, self.size)
            texs = [ctx.texture(size, 4, dtype="f4") for _ in range(self._osm_tex())]
            first = ctx.texture(size, 1, dtype="f4")
            depth = ctx.depth_texture(size)
            for t in texs:
                t.filter = (moderngl.LINEAR, moderngl.LINEAR)
            first.filter = depth.filter = (moderngl.NEAREST, moderngl.NEAREST)
            depth.compare_func = ""                  # read depths, not comparisons
            for t in texs + [first, depth]:
                t.repeat_x = t.repeat_y = False
            self._maps[key] = (texs, first, depth)
        return self._maps[key]

    def _clear(self, r, atlas):
        texs, first, depth = atlas
        for att, val in ((texs, 0.0), ([first], 3.4e38)):
            fbo = r.ctx.framebuffer(color_attachments=att)
            fbo.clear(val, val, val, val)
            fbo.release()
        fbo = r.ctx.framebuffer(depth_attachment=depth)
        fbo.clear(depth=1.0)
        fbo.release()

    def _shadow_pass(self, r, f, i, atlas):
        """Tile i of the atlases: the surfaces' depths, then the noise's deep opacity map (its
        Gaussians moved with the surfaces' depth across texels: osm.frag transport)."""
        import moderngl
        ctx = r.ctx
        texs, first, depth = atlas
        u0, v0, u1, v1 = f["box"]
        common = {"o_r": tuple(f["r"]), "o_u": tuple(f["u"]), "o_d": tuple(f["d"]),
                  "o_box": (u0, v0, 1.0 / (u1 - u0), 1.0 / (v1 - v0)),
                  "o_depth": (f["s_lo"], 1.0 / (f["s_hi"] - f["s_lo"]))}
        view = (i * self.size, 0, self.size, self.size)
        vbo = self.surface_vbo(ctx, r.anchor)
        if vbo is not None:                    # surfaces: depth only
            dfbo = ctx.framebuffer(depth_attachment=depth)
            dfbo.use()
            ctx.viewport = view
            prog = self._surface_program(r)
            context.set_uniforms(prog, {**r.uniforms(), **common, "light_view": True})
            self._draw_surfaces(r, prog, vbo, depth_only=True)
            dfbo.release()
        if r.n_kernels:
            prog = r.program("osm.vert", "osm.frag", {"OSM_LAYERS": self.layers})
            # each Gaussian filtered by the texel's box (variance texel^2 / 12), as the camera's
            # pixels filter it: the map's transmittance is the texel's mean (osm.frag)
            sig = f["texel"] * (1.0 / 12.0) ** 0.5
            u = {**r.uniforms(footprint=1), **common, "o_sigma": sig, "fp_ortho": True,
                 "fp_ortho_d": tuple(f["d"]), "fp_ortho_sigma": sig,
                 "s_start": f["s_start"], "dz": f["dz"], "o_tile": (i * self.size, self.size)}
            depth.use(location=9)
            ctx.enable(moderngl.BLEND)
            ctx.disable(moderngl.DEPTH_TEST)
            ctx.blend_func = (moderngl.ONE, moderngl.ONE)
            if self.deep:                      # pass 1: first-hit depth (MIN blending)
                ffbo = ctx.framebuffer(color_attachments=[first])
                ffbo.use()
                ctx.viewport = view
                context.set_uniforms(prog, {**u, "osm_pass": 1})
                ctx.blend_equation = moderngl.MIN
                r.draw_splats(prog, gauss=r.buffers["gaussians"], fp_name="footprints_light")
                ffbo.release()
                first.use(location=2)
            fbo = ctx.framebuffer(color_attachments=texs)
            fbo.use()
            ctx.viewport = view
            context.set_uniforms(prog, {**u, "osm_pass": 2 if self.deep else 0})
            ctx.blend_equation = moderngl.FUNC_ADD
            r.draw_splats(prog, gauss=r.buffers["gaussians"], fp_name="footprints_light")
            ctx.disable(moderngl.BLEND)
            fbo.release()
        ctx.viewport = (0, 0, r.camera.width, r.camera.height)

    def _bind_maps(self, atlas):
        texs, first, depth = atlas
        for j in range(4):                          # OSM_TEX = 4 atlases in the shader
            texs[min(j, len(texs) - 1)].use(location=3 + j)
        depth.use(location=7)
        first.use(location=8)

    def _shade(self, r):
        n = r.n_gaussians
        if "gaussians_lit" not in r.buffers or r.buffers["gaussians_lit"].size < max(n, 1) * 80:
            r._set_buffer("gaussians_lit", np.zeros(max(n, 1) * 20, np.float32).tobytes())
        cs = r.program("shade.comp")
        context.set_uniforms(cs, {**r.uniforms(), **self.uniforms})
        if self.hair is not None:
            self._bind_hair(r.ctx)
            af, ab = self.hair_albedos()
            context.set_uniforms(cs, {"ms_af": tuple(map(float, af)), "ms_ab": tuple(map(float, ab))})
        r.buffers["gaussians"].bind_to_storage_buffer(0)
        r.buffers["gaussians_lit"].bind_to_storage_buffer(11)
        context.dispatch(cs, n)
        r.ctx.memory_barrier()
        r.lit = True

    def _surface_program(self, r):
        return r.program("surface.vert", "surface.frag")

    def _draw_surfaces(self, r, prog, vbo, depth_only=False):
        import moderngl
        ctx = r.ctx
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.depth_func = "<"
        ctx.disable(moderngl.BLEND)
        vao = ctx.vertex_array(prog, [(vbo[0], "3f 3f 3f", "in_pos", "in_nrm", "in_rho")],
                               skip_errors=True)
        vao.render(moderngl.TRIANGLES, vertices=vbo[1])
        vao.release()
        ctx.disable(moderngl.DEPTH_TEST)

    def _surfaces(self, r):
        """Radiance behind the noise (H, W, 3); the clip distances and planes (bound at units
        15 and 13)."""
        import moderngl
        ctx, cam = r.ctx, r.camera
        W, H = cam.width, cam.height
        colour = r.target("surf_colour")
        dist = r.target("surf_dist", 1, "f4")
        depth = r.target("surf_depth", dtype="depth")
        fbo = ctx.framebuffer(color_attachments=[colour, dist], depth_attachment=depth)
        fbo.use()
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        dfbo = ctx.framebuffer(color_attachments=[dist])   # miss: no clip (huge distance)
        dfbo.clear(3.0e38, 3.0e38, 3.0e38, 3.0e38)
        dfbo.release()
        fbo.use()
        vbo = self.surface_vbo(ctx, r.anchor)
        if vbo is not None:
            prog = self._surface_program(r)
            near, far = self._clip_range(r)
            context.set_uniforms(prog, {**r.uniforms(), **self.uniforms, "light_view": False,
                                        "z_near": near, "z_far": far,
                                        "normal_offset": self._normal_offset(r)})
            self._draw_surfaces(r, prog, vbo)
        fbo.release()
        dist.use(location=15)
        self._planes(r, vbo).use(location=13)
        img = context.read_rgba(colour)
        hit = img[..., 3:] > 0.5
        return np.where(hit, img[..., :3], self.miss_radiance(r))

    def _planes(self, r, vbo):
        """The plane of the surface seen at each of CLIP_SUB x CLIP_SUB sub-pixels (n . x = c,
        camera-relative; 0: none): surface.frag plane_only, for common.glsl surface_at."""
        import moderngl
        ctx, cam = r.ctx, r.camera
        sub = max(1, min(CLIP_SUB, 4096 // max(cam.width, cam.height)))
        size = (cam.width * sub, cam.height * sub)
        key = ("surf_plane", size)
        if key not in r._targets:
            tex = ctx.texture(size, 4, dtype="f4")
            tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
            r._targets[key] = tex
            r._targets[("surf_plane_depth", size)] = ctx.depth_texture(size)
        plane, depth = r._targets[key], r._targets[("surf_plane_depth", size)]
        fbo = ctx.framebuffer(color_attachments=[plane], depth_attachment=depth)
        fbo.use()
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        if vbo is not None:
            prog = self._surface_program(r)
            near, far = self._clip_range(r)
            context.set_uniforms(prog, {**r.uniforms(), "light_view": False, "plane_only": True,
                                        "z_near": near, "z_far": far})
            ctx.viewport = (0, 0, size[0], size[1])
            self._draw_surfaces(r, prog, vbo)
            prog["plane_only"].value = False
            ctx.viewport = (0, 0, cam.width, cam.height)
        fbo.release()
        self.clip_sub = sub
        return plane

    def _normal_offset(self, r):
        f = self.shadow_frames(r.bounds, r.anchor) if self.shadows else []
        return float(2.0 * max([x["texel"] for x in f], default=0.0))

    def _clip_range(self, r):
        lo, hi = r.bounds
        sb = self.surface_bounds(anchor=r.anchor)
        if sb is not None:
            lo, hi = np.minimum(lo, sb[0]), np.maximum(hi, sb[1])
        o = r.eye
        far = float(np.linalg.norm(np.maximum(np.abs(lo - o), np.abs(hi - o)))) * 1.01 + 1e-6
        return max(far * 1e-5, 1e-6), far

    def miss_radiance(self, r):
        """What a camera ray that hits no surface sees: the environment, else the background."""
        cam = r.camera
        if self.environment is None:
            return np.asarray(r.scene_background, np.float32)
        key = (cam.width, cam.height, tuple(cam.origin), tuple(cam.basis()[2]))
        if self._env_cache is None or self._env_cache[0] != key:
            dirs = cam.pixel_rays()
            L = self.environment.eval(dirs.reshape(-1, 3)).reshape(cam.height, cam.width, 3)
            self._env_cache = (key, L.astype(np.float32))
        return self._env_cache[1]

