// Shared GLSL: the Gaussian record, the camera convention and the per-kernel ray integral.
// GLSL twin of mi_shellnoise/model/gaussian.py (closed form, docs/MODEL.md s3) and camera.py.

// One world-space Gaussian, frame made orthonormal at upload (x = mean + R diag(s) z):
// mean_mass = (mean, mass a), c_i = (column i of R, scale s_i), colour = (rgb, flat flag).
struct Gauss { vec4 mean_mass; vec4 c0; vec4 c1; vec4 c2; vec4 colour; };
layout(std430, binding = 0) readonly buffer GaussBuf { Gauss gs[]; };

uniform vec3 cam_o;        // camera origin
uniform vec3 cam_r;        // right
uniform vec3 cam_u;        // up
uniform vec3 cam_f;        // forward
uniform float cam_tan;     // tan(fov_y / 2)
uniform vec2 viewport;     // (W, H) pixels
uniform int group;         // Gaussians per kernel (consecutive in gs[])
uniform float rc;          // truncation radius r_c (Mahalanobis)
uniform float lowpass;     // EWA pixel-filter variance in px^2 (Eq. 4, docs/MODEL.md s10); 0: off
uniform int ns;            // samples per kernel ray (Eq. 10); 0: analytic optical depth

const float PI = 3.14159265358979;
const float TAU_CAP = 1e4;         // exp(-1e4) = 0 in float32: caps keep sums finite

// Ray direction through continuous image coordinates (px, py), (0,0) top-left (camera.py).
vec3 ray_dir(vec2 p) {
    float x = (2.0 * p.x / viewport.x - 1.0) * cam_tan * viewport.x / viewport.y;
    float y = (1.0 - 2.0 * p.y / viewport.y) * cam_tan;
    return normalize(cam_f + x * cam_r + y * cam_u);
}
// gl_FragCoord is bottom-up: pixel (i, j) of the top-first image has centre (i+.5, H-j-.5).
#ifdef FRAGMENT
vec3 frag_ray() { return ray_dir(vec2(gl_FragCoord.x, viewport.y - gl_FragCoord.y)); }
// Opaque surfaces in front of the noise (realtime/lighting.py): every ray is integrated only up
// to the distance of the surface this pixel sees (R32F at unit 15, rendered by surface.frag).
uniform bool use_clip;
layout(binding = 15) uniform sampler2D clip_tex;
float clip_tmax() { return use_clip ? texelFetch(clip_tex, ivec2(gl_FragCoord.xy), 0).r : 3.4e38; }
#else
float clip_tmax() { return 3.4e38; }
#endif

// World std dev of the pixel filter at the depth of x (the EWA low-pass, Eq. 4): one pixel
// spans 2 z tan / H at depth z. Dilating each axis s -> sqrt(s^2 + sigma^2) convolves the
// Gaussian with an isotropic 3D Gaussian: the line integral seen along the ray is the
// projected 2D Gaussian convolved with the screen filter (the 3DGS dilation), mass kept.
float filter_sigma(vec3 x) {
    float z = max(dot(x - cam_o, cam_f), 0.0);
    return sqrt(lowpass) * 2.0 * z * cam_tan / viewport.y;
}
vec3 dilated_scale(Gauss g) {
    vec3 s = vec3(g.c0.w, g.c1.w, g.c2.w);
    float sg = filter_sigma(g.mean_mass.xyz);
    s = sqrt(s * s + sg * sg);
    return max(s, vec3(1e-7 * max(s.x, max(s.y, s.z))));   // sheet with lowpass off: 1e-7 thin
}

// erf / erfc (Abramowitz-Stegun 7.1.26, |error| < 1.5e-7); erfc without 1 - erf cancellation in
// the tail (relative error 5e-5 at u = 3/sqrt2, 4e-3 at 6/sqrt2: tests/test_realtime_glsl_probe.py).
float erfc_pos(float x) {   // x >= 0
    float t = 1.0 / (1.0 + 0.3275911 * x);
    float p = t * (0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027
              + t * 1.061405429))));
    return p * exp(-x * x);
}
float erf_s(float x) { float e = 1.0 - erfc_pos(abs(x)); return x < 0.0 ? -e : e; }
float erf_diff(float u0, float u1) {      // erf(u1) - erf(u0), u0 <= u1, no tail cancellation
    if (u0 >= 0.0) return erfc_pos(u0) - erfc_pos(u1);
    if (u1 <= 0.0) return erfc_pos(-u1) - erfc_pos(-u0);
    return erf_s(u1) - erf_s(u0);
}
float opacity(float tau) { return tau < 1e-4 ? tau * (1.0 - 0.5 * tau) : 1.0 - exp(-tau); }

// One truncated Gaussian along o + t d (|d| = 1), t >= 0: the closed form of docs/MODEL.md s3 in
// the Gaussian's whitened frame, exponent by Lagrange's identity |o' x d'|^2 / |d'|^2.
struct Seg { float tc; float sig; float half_len; float line; };  // centre, width, support, mass
// From the whitened ray: qo = S'^-1 R^T (o - mean), qd = S'^-1 R^T d (|d| = 1), the mass a and
// the product sprod = sx sy sz of the (dilated) scales.
Seg seg_whitened(vec3 qo, vec3 qd, float a, float sprod) {
    float qd2 = dot(qd, qd);
    vec3 cr = cross(qo, qd);
    float e2 = dot(cr, cr) / qd2;
    Seg r;
    r.tc = -dot(qo, qd) / qd2;
    r.sig = inversesqrt(qd2);
    r.half_len = e2 < rc * rc ? r.sig * sqrt(rc * rc - e2) : -1.0;
    // |d'| sx sy sz: for a thin sheet |qd| ~ 1/sz and sprod ~ sz, a product of moderate floats
    r.line = a * exp(-0.5 * e2) / (2.0 * PI * sqrt(qd2) * sprod);
    return r;
}
Seg gauss_seg(Gauss g, vec3 o, vec3 d) {
    vec3 s = dilated_scale(g);
    mat3 R = mat3(g.c0.xyz, g.c1.xyz, g.c2.xyz);
    return seg_whitened(((o - g.mean_mass.xyz) * R) / s, (d * R) / s, g.mean_mass.w, s.x * s.y * s.z);
}
float seg_tau(Seg r, float t0, float t1) {    // optical depth over [t0, t1] (clamped to support)
    // relative to the centre: a thin sheet's support (~1e-7 t_c) survives float32 rounding
    float a = max(t0 - r.tc, -r.half_len), b = min(t1 - r.tc, r.half_len);
    if (b <= a || r.half_len < 0.0) return 0.0;
    float k = 1.0 / (r.sig * sqrt(2.0));
    if (a == -r.half_len && b == r.half_len)      // the whole support: one erf
        return min(r.line * (1.0 - erfc_pos(b * k)), TAU_CAP);
    return min(0.5 * r.line * erf_diff(a * k, b * k), TAU_CAP);
}

// A kernel (group consecutive Gaussians) seen along one ray: premultiplied colour C, opacity
// alpha, optical depth tau and its tau-weighted depth t (Eq. 10's K~(d, p_j)); e2 / te: the
// smallest squared Mahalanobis distance of the ray to a Gaussian centre, and that Gaussian's
// depth (instancing's opaque shape). Programs are compiled per kernel size: KG = group.
#ifndef KG
#define KG MAX_GAUSSIANS
#endif
struct KEval { vec3 C; float alpha; float tau; float t; float e2; float te; vec3 ce; };  // ce: colour at e2

// From the kernel's Gaussians along the ray (sg) and their colours. ns = 0: analytic, exact
// opacity 1 - exp(-sum tau_g), colour the extinction-weighted mean. ns > 0: Eq. 10, ns
// midpoint slices of the kernel's ray segment composited front to back; a Gaussian thinner
// than a slice (a sheet) is one sample at the ray-sheet crossing.
KEval kernel_from_segs(Seg sg[KG], vec3 col[KG]) {
    KEval e = KEval(vec3(0.0), 0.0, 0.0, 0.0, 3.4e38, 0.0, vec3(0.0));
    float ttau = 0.0, lo = 3.4e38, hi = -3.4e38, tmax = clip_tmax();
    vec3 ctau = vec3(0.0);
    for (int i = 0; i < KG; ++i) {
        Seg r = sg[i];
        if (r.half_len < 0.0 || !(r.line > 0.0)) continue;
        float e2 = rc * rc - (r.half_len / r.sig) * (r.half_len / r.sig);
        if (e2 < e.e2 && r.tc > 0.0 && r.tc < tmax) { e.e2 = e2; e.te = r.tc; e.ce = col[i]; }
        float tau = seg_tau(r, 0.0, tmax);
        e.tau += tau;
        ttau += tau * r.tc;
        ctau += tau * col[i];
        if (tau > 0.0) {
            lo = min(lo, max(r.tc - r.half_len, 0.0));
            hi = max(hi, min(r.tc + r.half_len, tmax));
        }
    }
    if (!(e.tau > 0.0)) return e;
    e.t = ttau / e.tau;
    float dt = (hi - lo) / float(max(ns, 1));
    if (ns <= 0 || !(dt > 0.0)) {               // analytic (or thinner than float32 resolves)
        e.alpha = opacity(e.tau);
        e.C = e.alpha * ctau / e.tau;
        return e;
    }
    float T = 1.0, tau_sum = 0.0;
    for (int u = 0; u < ns; ++u) {
        float a = lo + dt * float(u), b = a + dt, tm = a + 0.5 * dt;
        float tau_u = 0.0;
        vec3 c_u = vec3(0.0);
        for (int i = 0; i < KG; ++i) {
            if (sg[i].half_len < 0.0) continue;
            float ti;
            if (2.0 * sg[i].half_len < dt) {           // thin: its whole depth at its crossing
                ti = (sg[i].tc >= a && sg[i].tc < b) ? seg_tau(sg[i], 0.0, tmax) : 0.0;
            } else {                                   // point sample of the extinction
                float x = (tm - sg[i].tc) / sg[i].sig;
                ti = abs(tm - sg[i].tc) < sg[i].half_len ?
                     sg[i].line / (sqrt(2.0 * PI) * sg[i].sig) * exp(-0.5 * x * x) * dt : 0.0;
            }
            tau_u += ti;
            c_u += ti * col[i];
        }
        if (tau_u > 0.0) {
            float al = opacity(min(tau_u, TAU_CAP));
            e.C += T * al * c_u / tau_u;
            T *= 1.0 - al;
            tau_sum += tau_u;
        }
    }
    e.tau = min(tau_sum, TAU_CAP);
    e.alpha = opacity(e.tau);          // = 1 - prod(1 - alpha_u), without 1 - T cancellation
    return e;
}

// The same from the Gaussian buffer (full-screen passes: hybrid's resolve).
KEval kernel_eval(int k, vec3 o, vec3 d) {
    Seg sg[KG];
    vec3 col[KG];
    for (int i = 0; i < KG; ++i) {
        Gauss g = gs[k * KG + i];
        sg[i] = gauss_seg(g, o, d);
        col[i] = g.mean_mass.w > 0.0 ? g.colour.rgb : vec3(0.0);
    }
    return kernel_from_segs(sg, col);
}

// Depth mapped to [0, 1] for depth tests: log scale over [1e-6, 1e6] (24-bit buffer:
// relative depth resolution 1.6e-6 at any distance).
float log_depth(float t) { return clamp((log(max(t, 1e-6)) + 13.815511) / 27.631021, 0.0, 1.0); }
