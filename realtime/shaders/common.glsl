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
uniform float lowpass;     // pixel-filter variance in px^2 (Eq. 4, docs/MODEL.md s10); 0: off
uniform int footprint;     // pixel footprint (footprint.py): 2 box, 1 Gaussian, 0 optical depth only
uniform int ns;            // samples per kernel ray (Eq. 10); 0: analytic optical depth

// Programs are compiled per kernel size: KG = group (Gaussians per kernel).
#ifndef KG
#define KG MAX_GAUSSIANS
#endif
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
vec2 frag_pos() { return vec2(gl_FragCoord.x, viewport.y - gl_FragCoord.y); }   // image coords
vec3 frag_ray() { return ray_dir(frag_pos()); }
#endif
// Opaque surfaces in front of the noise (realtime/lighting.py, rendered by surface.frag): the
// distance of the surface each pixel sees along its ray (R32F at unit 15) and, at clip_sub x
// clip_sub times the resolution, the plane of the surface seen there (RGBA32F at unit 13: the
// unit normal n towards the camera and c = n . (P - cam_o); n = 0: none). A Gaussian keeps the
// fraction of it in front of the surface under its own centre (surface_at), in whichever pixel
// it is drawn (gauss_clip), measured on its own, unfiltered profile along the ray: the pixel
// filter dilates a Gaussian in depth as well, which a line integral ignores but a cut at a
// surface does not (a fur root dilated to a pixel's size would lose half of itself). Cut at the
// pixel ray's own surface point instead, a kernel on a slanted body is wholly in front or wholly
// behind; with the filtered profile cut, a sphere's rings at 32x32 lost 18 % of their coverage.
// The pixel's own surface still hides a Gaussian lying more than half its support behind it
// (another surface in front: an occluder).
uniform bool use_clip;
uniform int clip_sub;
layout(binding = 15) uniform sampler2D clip_tex;
layout(binding = 13) uniform sampler2D plane_tex;
#ifdef FRAGMENT
float clip_tmax() { return use_clip ? texelFetch(clip_tex, ivec2(gl_FragCoord.xy), 0).r : 3.4e38; }
// The plane of this pixel's own surface (the sub-pixel at its centre).
vec4 pixel_plane() {
    return use_clip ? texelFetch(plane_tex, ivec2(gl_FragCoord.xy * float(clip_sub)), 0) : vec4(0.0);
}
#else
float clip_tmax() { return 3.4e38; }
vec4 pixel_plane() { return vec4(0.0); }
#endif
// The plane of the surface under point mc (relative to cam_o): the sub-pixel it projects to.
vec4 surface_at(vec3 mc) {
    float z = dot(mc, cam_f);
    if (!use_clip || !(z > 0.0)) return vec4(0.0);
    vec2 ndc = vec2(dot(mc, cam_r) / (cam_tan * viewport.x / viewport.y), dot(mc, cam_u) / cam_tan) / z;
    if (!(max(abs(ndc.x), abs(ndc.y)) < 1.0)) return vec4(0.0);
    ivec2 size = textureSize(plane_tex, 0);                  // GL rows: bottom first, as NDC
    return texelFetch(plane_tex, clamp(ivec2((0.5 * ndc + 0.5) * vec2(size)), ivec2(0), size - 1), 0);
}
// World std dev of the pixel filter at the depth of x (the EWA low-pass, Eq. 4): one pixel
// spans 2 z tan / H at depth z. Dilating each axis s -> sqrt(s^2 + sigma^2) convolves the
// Gaussian with an isotropic 3D Gaussian: the line integral seen along the ray is the
// projected 2D Gaussian convolved with the screen filter (the 3DGS dilation), mass kept.
// fp_ortho: an orthographic view along fp_ortho_d whose filter has the world std dev
// fp_ortho_sigma everywhere (a shadow map's texels: lighting.py, osm.vert/.frag); the pixel
// footprint below then filters for it (the moment-matched Gaussian filter, no box shape).
uniform bool fp_ortho;
uniform vec3 fp_ortho_d;
uniform float fp_ortho_sigma;
float filter_sigma(vec3 x) {
    if (fp_ortho) return fp_ortho_sigma;
    float z = max(dot(x - cam_o, cam_f), 0.0);
    return sqrt(lowpass) * 2.0 * z * cam_tan / viewport.y;
}
// kk = (kappa0, kappa1): the moment-matched filter (kernel_footprint) scales the covariance by
// kappa0 before the filter's variance is added and divides the sum by kappa1; (1, 1): dilation.
vec3 filtered_scale(Gauss g, vec2 kk) {
    vec3 s = vec3(g.c0.w, g.c1.w, g.c2.w);
    float sg = filter_sigma(g.mean_mass.xyz);
    s = sqrt((kk.x * s * s + sg * sg) / kk.y);
    return max(s, vec3(1e-7 * max(s.x, max(s.y, s.z))));   // sheet with lowpass off: 1e-7 thin
}
vec3 dilated_scale(Gauss g) { return filtered_scale(g, vec2(1.0)); }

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

// ---- Pixel footprint (realtime/footprint.py is the float64 twin and the derivation) ----
// Ein(x) = int_0^x (1 - e^-t) / t dt: 2 pi P Ein(tau0) is the opacity integral of a Gaussian of
// peak optical depth tau0 and projected area factor P. Series below 1, A&S 5.1.54 above.
const float EIN_C[21] = float[21](1.000000000e+00, -2.500000000e-01, 5.555555556e-02, -1.041666667e-02, 1.666666667e-03, -2.314814815e-04, 2.834467120e-05, -3.100198413e-06, 3.061924358e-07, -2.755731922e-08, 2.277464399e-09, -1.739729749e-10, 1.235311064e-11, -8.193389713e-13, 5.098109155e-14, -2.987173333e-15, 1.653798385e-16, -8.677337205e-18, 4.326650130e-19, -2.055158812e-20, 9.320448125e-22);
float ein(float x) {
    if (x < 1.0) {                  // Horner on the series' first 11 terms: < 3e-9 at x = 1
        float e = EIN_C[10];
        for (int n = 9; n >= 0; --n) e = e * x + EIN_C[n];
        return e * x;
    }
    float p = (((x + 8.5733287401) * x + 18.0590169730) * x + 8.6347608925) * x + 0.2677737343;
    float q = (((x + 9.5733223454) * x + 25.6329561486) * x + 21.0996530827) * x + 3.9584969228;
    return p / q * exp(-x) / x + log(x) + 0.5772156649;
}
float ein_inv(float y) {               // Ein^-1, three Newton steps from a two-sided start
    if (!(y > 0.0)) return 0.0;
    float x = y < 1.0 ? y * (1.0 + 0.25 * y + 0.0625 * y * y) : exp(y - 0.5772156649);
    for (int i = 0; i < 3; ++i) {
        float dfdx = x < 1e-4 ? 1.0 - 0.5 * x : (1.0 - exp(-x)) / x;
        x = max(x - (ein(x) - y) / max(dfdx, 1e-30), 0.5 * x);
    }
    return x;
}
// sqrt(det) of the projected covariance R diag(s)^2 R^T along d, dR = R^T d (finite for sheets)
float projected_area(vec3 s, vec3 dR) {
    return length(vec3(dR.x * s.y * s.z, dR.y * s.x * s.z, dR.z * s.x * s.y));
}
// Fraction of a 3D Gaussian's mass within Mahalanobis radius rc (chi-square, 3 dof).
float mass_in_rc() { return erf_s(rc / sqrt(2.0)) - sqrt(2.0 / PI) * rc * exp(-0.5 * rc * rc); }
// Opacity integral over 2 pi P of a Gaussian truncated at rc, of peak optical depth x: the disc
// rc of the untruncated profile, Ein(x) - Ein(x e^-U), U = rc^2 / 2, times mc / (1 - e^-U)
// (faint kernels: exactly their truncated mass mc x). Its inverse by Newton from Ein's.
float ein_rc(float x) {
    float q = exp(-0.5 * rc * rc);
    return mass_in_rc() / (1.0 - q) * (ein(x) - ein(x * q));
}
float ein_rc_inv(float y) {
    if (!(y > 0.0)) return 0.0;
    float q = exp(-0.5 * rc * rc), K = mass_in_rc() / (1.0 - q);
    float x = max(ein_inv(y / K), 1e-30);
    for (int i = 0; i < 4; ++i) {
        float d = K * ((1.0 - exp(-x)) - (1.0 - exp(-x * q))) / x;
        x = clamp(x - (ein_rc(x) - y) / max(d, 1e-30), 0.5 * x, 4.0 * x);
    }
    return x;
}
// Ein(x) and the second moment F1(x) = int_0^inf u (1 - exp(-x e^-u)) du of the opacity profile
// of a unit-peak Gaussian of peak x (footprint.py ein, f1), together: one alternating series
// below 4 (x^n / n! over n and n^2; x F1' = Ein), A&S 5.1.54 and F1's asymptotic expansion
// (3e-4 at 4) above.
const float F1_C[21] = float[21](1.000000000e+00, -1.250000000e-01, 1.851851852e-02, -2.604166667e-03, 3.333333333e-04, -3.858024691e-05, 4.049238743e-06, -3.875248016e-07, 3.402138176e-08, -2.755731922e-09, 2.070422181e-10, -1.449774791e-11, 9.502392803e-13, -5.852421223e-14, 3.398739436e-15, -1.866983333e-16, 9.728225794e-18, -4.820742892e-19, 2.277184279e-20, -1.027579406e-21, 4.438308631e-23);
vec2 ein_f1(float x) {
    if (x < 4.0) {               // Horner: sum c_n x^n, c_n = (-1)^(n+1) / (n! n) and / (n! n^2)
        float e = EIN_C[20], f = F1_C[20];
        for (int n = 19; n >= 0; --n) { e = e * x + EIN_C[n]; f = f * x + F1_C[n]; }
        return vec2(e * x, f * x);
    }
    float l = log(x);
    return vec2(ein(x), 0.5 * l * l + 0.5772156649 * l + 0.9890559953);   // gamma^2/2 + pi^2/12
}
// The truncated profile over 2 pi P (ein_rc's disc of radius rc, U = rc^2 / 2, q = e^-U, K =
// mc / (1 - q)): (ein_rc, second moment f1_rc = K (F1(x) - F1(x q) - U Ein(x q)), t dE/dt,
// t dF/dt) at x.
vec4 trunc_moments(float x, float U, float q, float K) {
    vec2 a = ein_f1(x), b = ein_f1(x * q);
    float eq = exp(-x * q);         // opacity(): 1 - e^-u without cancellation for small x
    return K * vec4(a.x - b.x, a.y - b.y - U * b.x, eq * opacity(x * (1.0 - q)),
                    a.x - b.x - U * opacity(x * q));
}
// kappa: the opacity's covariance over the optical depth's (f1_rc / ein_rc, 1 for faint
// kernels, 2.37 at saturation for r_c = 3), from trunc_moments; k0n = 1 - U q / (1 - q).
float kappa_of(vec4 m, float x, float k0n) { return x > 1e-6 ? m.y / max(m.x, 1e-30) / k0n : 1.0; }
// t in (0, tau0] with ein_rc(t) / kappa(t) = y: Newton on the log in log t from the tangent at
// tau0 (footprint.py moment_peak), 5 steps kept in [y / mc, tau0]; returns (t, kappa(t)).
vec2 moment_peak(float y, float tau0, float U, float q, float K, float k0n) {
    if (!(y > 0.0) || !(tau0 > 0.0)) return vec2(0.0, 1.0);
    float lo = log(max(y / (K * (1.0 - q)), 1e-30)), hi = log(tau0), ly = log(max(y / k0n, 1e-30));
    float s = hi;
    vec4 m;
    for (int i = 0; i < 5; ++i) {
        m = trunc_moments(exp(s), U, q, K);
        float E = max(m.x, 1e-30), Fm = max(m.y, 1e-30);
        s = clamp(s - (2.0 * log(E) - log(Fm) - ly) / max(2.0 * m.z / E - m.w / Fm, 1e-6), lo, hi);
    }
    float t = exp(s);
    return vec2(t, kappa_of(trunc_moments(t, U, q, K), t, k0n));
}
// One Gaussian seen along d (unit), lengths in units of L (float32 range): peak optical depth
// tau0 and projected area factor P unfiltered, tau1 and Pf filtered, with tau1 the peak that
// keeps the opacity integral A = 2 pi P ein_rc(tau0) (coverage-preserving filter, c = tau1 / (rho tau0)).
struct Peaks { float tau0; float P; float tau1; float Pf; };
Peaks gauss_peaks(Gauss g, vec3 d, float L, bool filtered) {   // filtered: solve tau1
    float a = g.mean_mass.w / (L * L);
    vec3 dR = d * mat3(g.c0.xyz, g.c1.xyz, g.c2.xyz);
    vec3 s = vec3(g.c0.w, g.c1.w, g.c2.w) / L, sf = dilated_scale(g) / L;
    Peaks r;
    r.P = projected_area(s, dR);
    r.Pf = projected_area(sf, dR);
    r.tau0 = r.P > a / (2.0 * PI * TAU_CAP) ? a / (2.0 * PI * r.P) : TAU_CAP;
    r.tau1 = filtered && r.P < r.Pf ? ein_rc_inv(r.P / r.Pf * ein_rc(r.tau0)) : r.tau0;
    return r;
}
// Instancing's opaque shape of the same coverage: the squared Mahalanobis radius (in the
// filtered Gaussian's metric) of the ellipse whose area is the Gaussian's opacity integral,
// pi r^2 P' = 2 pi P ein_rc(tau0): a faint kernel is a small opaque dot, a dense one nearly its
// whole support; sampled at pixel centres the expected coverage is the kernel's.
float cover_radius2(Gauss g) {
    vec3 m = g.mean_mass.xyz - cam_o;
    vec3 sf = dilated_scale(g);
    float L = max(sf.x, max(sf.y, sf.z));
    if (!(dot(m, m) > 0.0) || !(L > 0.0) || !(g.mean_mass.w > 0.0)) return 0.0;
    Peaks pk = gauss_peaks(g, normalize(m), L, true);
    return pk.Pf > 0.0 ? min(2.0 * pk.P / pk.Pf * ein_rc(pk.tau0), rc * rc) : 0.0;
}
// A Gaussian's opacity as a Gaussian of its peak opacity and opacity integral, in the plane
// across d (basis e1, e2): peak a0, covariance S = (xx, xy, yy), centre c (units of L).
struct Blob { float a0; vec3 S; vec2 c; };
Blob opacity_blob(Gauss g, vec3 s, float tau, vec3 e1, vec3 e2, float L) {
    mat3 R = mat3(g.c0.xyz, g.c1.xyz, g.c2.xyz);
    vec3 u = (e1 * R) * s / L, v = (e2 * R) * s / L;
    float a0 = opacity(tau * erf_s(rc / sqrt(2.0)));      // the centre line, truncated
    float k = a0 > 0.0 ? ein_rc(tau) / a0 : 1.0;          // area of alpha over area of tau
    vec3 m = (g.mean_mass.xyz - cam_o) / L;
    return Blob(a0, k * vec3(dot(u, u), dot(u, v), dot(v, v)), vec2(dot(m, e1), dot(m, e2)));
}
float blob_overlap(Blob p, Blob q) {      // integral of alpha_p alpha_q over the plane
    vec3 S = p.S + q.S;
    float det = S.x * S.z - S.y * S.y;
    if (!(det > 0.0) || !(p.a0 * q.a0 > 0.0)) return 0.0;
    float dp = max(p.S.x * p.S.z - p.S.y * p.S.y, 0.0), dq = max(q.S.x * q.S.z - q.S.y * q.S.y, 0.0);
    vec2 dc = p.c - q.c;
    float e = (S.z * dc.x * dc.x - 2.0 * S.y * dc.x * dc.y + S.x * dc.y * dc.y) / det;
    return p.a0 * q.a0 * 2.0 * PI * sqrt(dp * dq / det) * exp(-0.5 * e);
}
// The pixel box's shape (footprint 2). screen_footprint: a Gaussian's projected centre
// (image px, top-left origin) and std devs (px) along x and y of an axis-aligned stand-in for
// its projected covariance (affine at the centre, EWA's Jacobian): the marginals times
// (1 - r^2)^(1/4), r their correlation, so that sx sy = sqrt(det) and the coverage is kept.
// z < 0: no box (crossing or behind the camera plane, or wider than 8 px: box = Gaussian).
vec4 screen_footprint(Gauss g) {
    vec3 m = g.mean_mass.xyz - cam_o;
    mat3 R = mat3(g.c0.xyz, g.c1.xyz, g.c2.xyz);
    vec3 s = vec3(g.c0.w, g.c1.w, g.c2.w);
    float z = dot(m, cam_f), ext = rc * length(s * (cam_f * R));
    if (fp_ortho || footprint < 2 || !(lowpass > 0.0) || !(z - ext > 1e-5 * length(m)))
        return vec4(0.0, 0.0, -1.0, -1.0);
    float k = viewport.y / (2.0 * cam_tan);             // px per unit of x/z (and y/z)
    float xr = dot(m, cam_r) / z, yu = dot(m, cam_u) / z;
    vec3 jx = (k / z) * (cam_r - xr * cam_f), jy = (k / z) * (cam_u - yu * cam_f);
    vec3 ax = s * (jx * R), ay = s * (jy * R);
    vec2 sig = vec2(length(ax), length(ay));
    if (min(sig.x, sig.y) > 8.0) return vec4(0.0, 0.0, -1.0, -1.0);
    float r = sig.x * sig.y > 0.0 ? clamp(dot(ax, ay) / (sig.x * sig.y), -1.0, 1.0) : 0.0;
    return vec4(0.5 * viewport.x + k * xr, 0.5 * viewport.y - k * yu, sig * sqrt(sqrt(1.0 - r * r)));
}
// Per axis: the box of variance lowpass (width sqrt(12 lowpass)) convolved with N(0, sig^2),
// over its Gaussian approximation N(0, sig^2 + lowpass), at offset d from the centre.
float box_ratio(float d, float sig) {
    float w = sqrt(12.0 * lowpass), v = sig * sig + lowpass;
    float k = 1.0 / (sqrt(2.0) * max(sig, 1e-4 * w));
    float box = 0.5 * erf_diff((d - 0.5 * w) * k, (d + 0.5 * w) * k) / w;
    float gau = exp(-0.5 * d * d / v) * inversesqrt(2.0 * PI * v);
    return gau > 1e-30 ? box / gau : 0.0;
}
// How much of the box a Gaussian takes: 1 below 0.35 box widths, 0 above 0.7 (its larger axis-
// aligned std dev). The box's shape matters for sub-pixel Gaussians (their deposit must not
// depend on where in the pixel they lie); for wider ones its Gaussian approximation is exact to
// the ripple 2 exp(-2 pi^2 (s^2 + 1/12)) < 0.2 %, and the axis-aligned stand-in of an elongated,
// rotated one (a grass blade) would misshape it.
float box_weight(vec4 fp) {
    return fp.z < 0.0 ? 0.0 : smoothstep(0.7, 0.35, max(fp.z, fp.w) / sqrt(12.0 * lowpass));
}
// Factor turning a Gaussian's filtered optical depth at image point p into its box-filtered one.
float box_factor(vec2 p, vec4 fp) {
    float b = box_weight(fp);
    if (!(b > 0.0)) return 1.0;
    return mix(1.0, box_ratio(p.x - fp.x, fp.z) * box_ratio(p.y - fp.y, fp.w), b);
}
// Mass factor of the pixel box (footprint 2) for Gaussians of projected std devs (sx, sy) up
// to BOX_SIGMA_MAX box widths: the table footprint.box_table solved numerically (the box-shaped,
// truncated profile the fragments draw keeps the exact opacity integral), sampled trilinearly.
layout(binding = 14) uniform sampler3D box_c;       // x: log10 tau0 in [-4, 4], y: sx, z: sy
const float BOX_SIGMA_MAX = 2.0;
float box_scale(float tau0, vec2 sig) {
    vec3 n = vec3(textureSize(box_c, 0));
    vec2 u = clamp(2.0 * sig / (1.0 + 2.0 * sig), 0.0, 0.8) / 0.8;
    float v = (clamp(log(max(tau0, 1e-30)) / log(10.0), -4.0, 4.0) + 4.0) / 8.0;
    vec3 t = (vec3(v, u) * (n - 1.0) + 0.5) / n;
    return texture(box_c, t).r;
}
// Mass factors of kernel k's Gaussians under the pixel filter (footprint >= 1), seen along the
// ray to the kernel's centre: each Gaussian's c (its opacity integral kept), times the kernel's
// f = (A - O) / (A - O'), A = sum A_i, O and O' the pairwise overlaps of the Gaussians' opacity
// blobs unfiltered and filtered (1 - prod(1 - alpha_i) to second order): the kernel's opacity
// integral kept, not only its Gaussians' (a fur strand's root and tip overlap by 8 %).
void kernel_footprint(int k, out float cs[KG], out vec2 kk[KG]) {
    for (int i = 0; i < KG; ++i) { cs[i] = 1.0; kk[i] = vec2(1.0); }
    if (footprint == 0) return;
    vec3 c = vec3(0.0);
    float w = 0.0, L = 0.0;
    for (int i = 0; i < KG; ++i) {
        Gauss g = gs[k * KG + i];
        vec3 sf = dilated_scale(g);
        c += max(g.mean_mass.w, 0.0) * g.mean_mass.xyz;
        w += max(g.mean_mass.w, 0.0);
        L = max(L, max(sf.x, max(sf.y, sf.z)));
    }
    vec3 m = (w > 0.0 ? c / w : gs[k * KG].mean_mass.xyz) - cam_o;
    if (!(fp_ortho || dot(m, m) > 0.0) || !(L > 0.0)) return;
    vec3 d = fp_ortho ? fp_ortho_d : normalize(m);
    float U = 0.5 * rc * rc, q = exp(-U), K = mass_in_rc() / (1.0 - q), k0n = 1.0 - U * q / (1.0 - q);
    Peaks pk[KG];
    float tauf[KG];                                         // filtered peak along d
    for (int i = 0; i < KG; ++i) {
        Gauss g = gs[k * KG + i];
        pk[i] = gauss_peaks(g, d, L, false);
        float a = g.mean_mass.w / (L * L);
        tauf[i] = pk[i].tau1;
        if (!(pk[i].Pf > 0.0) || !(a > 0.0)) continue;
        // Moment-matched filter (footprint.py moment_filter): the box-filtered opacity has the
        // kernel's opacity integral and covariance kappa0 Sigma + B (a dense kernel's opacity
        // is wider than its optical depth: kappa0 > 1); the filtered Gaussian, of covariance
        // (kappa0 Sigma + B) / kappa1 and peak t, has both. Dilating by B alone (kappa = 1)
        // keeps the integral but narrows a dense blade's long axis (its tips lose coverage).
        vec3 dR = d * mat3(g.c0.xyz, g.c1.xyz, g.c2.xyz);
        vec3 s = vec3(g.c0.w, g.c1.w, g.c2.w) / L;
        float sg = filter_sigma(g.mean_mass.xyz) / L;
        vec4 m0 = trunc_moments(pk[i].tau0, U, q, K);
        float k0 = kappa_of(m0, pk[i].tau0, k0n);
        float Pm = projected_area(sqrt(k0 * s * s + sg * sg), dR);
        vec2 tk = Pm > 0.0 ? moment_peak(pk[i].P / Pm * m0.x, pk[i].tau0, U, q, K, k0n)
                           : vec2(pk[i].tau0, k0);
        float t = tk.x, k1 = tk.y;
        float cm = t * 2.0 * PI * Pm / (k1 * a);
        cs[i] = cm;
        kk[i] = vec2(k0, k1);
        tauf[i] = t;
        vec4 fp = screen_footprint(g);
        vec2 sw = fp.zw / sqrt(12.0 * lowpass);             // std devs in box widths
        float bw = box_weight(fp);
        if (fp.z >= 0.0 && max(sw.x, sw.y) <= BOX_SIGMA_MAX && bw > 0.0) {
            if (pk[i].P < pk[i].Pf) pk[i].tau1 = ein_rc_inv(pk[i].P / pk[i].Pf * ein_rc(pk[i].tau0));
            // the box's factor over the Gaussian filter's, both for the axis-aligned stand-in
            // (exact for an axis-aligned Gaussian; a rotated one keeps its own Gaussian factor),
            // on the dilated Gaussian (kappa = 1) the box's table was solved for; blended in
            // below 0.7 box widths, shape (kk) and mass factor together
            vec2 v = sw * sw + 1.0 / 12.0;
            float rho = sw.x * sw.y * inversesqrt(v.x * v.y);
            float cg = rho > 0.0 && rho < 1.0 ? ein_rc_inv(rho * ein_rc(pk[i].tau0)) / (rho * pk[i].tau0) : 1.0;
            float cb = pk[i].tau1 * 2.0 * PI * pk[i].Pf / a * box_scale(pk[i].tau0, sw) / max(cg, 1e-30);
            cs[i] = pow(max(cm, 1e-30), 1.0 - bw) * pow(max(cb, 1e-30), bw);
            kk[i] = mix(kk[i], vec2(1.0), bw);
            float Pk = projected_area(filtered_scale(g, kk[i]) / L, dR);
            tauf[i] = Pk > 0.0 ? cs[i] * a / (2.0 * PI * Pk) : pk[i].tau1;
        }
    }
#if KG > 1
    vec3 e1 = normalize(cross(d, abs(d.y) < 0.9 ? vec3(0.0, 1.0, 0.0) : vec3(1.0, 0.0, 0.0)));
    vec3 e2 = cross(d, e1);
    Blob b0[KG], b1[KG];
    float A = 0.0;
    for (int i = 0; i < KG; ++i) {
        Gauss g = gs[k * KG + i];
        b0[i] = opacity_blob(g, vec3(g.c0.w, g.c1.w, g.c2.w), pk[i].tau0, e1, e2, L);
        b1[i] = opacity_blob(g, filtered_scale(g, kk[i]), tauf[i], e1, e2, L);
        A += g.mean_mass.w > 0.0 ? 2.0 * PI * pk[i].P * ein_rc(pk[i].tau0) : 0.0;
    }
    float O0 = 0.0, O1 = 0.0;
    for (int i = 0; i < KG; ++i)
        for (int j = i + 1; j < KG; ++j) { O0 += blob_overlap(b0[i], b0[j]); O1 += blob_overlap(b1[i], b1[j]); }
    float f = A > 0.0 ? clamp((A - O0) / max(A - O1, 0.1 * A), 0.25, 4.0) : 1.0;
    for (int i = 0; i < KG; ++i) cs[i] *= f;
#endif
}
// The same, read from footprint.comp's pre-pass when the drawing program has it (fp_ready).
#ifndef FOOTPRINT_PASS
layout(std430, binding = 13) readonly buffer FpBuf { vec4 fps[]; };
uniform bool fp_ready;
void kernel_footprint_get(int k, out float cs[KG], out vec2 kk[KG]) {
    if (!fp_ready) { kernel_footprint(k, cs, kk); return; }
    for (int i = 0; i < KG; ++i) { vec4 v = fps[k * KG + i]; cs[i] = v.x; kk[i] = v.yz; }
}
#else
void kernel_footprint_get(int k, out float cs[KG], out vec2 kk[KG]) { kernel_footprint(k, cs, kk); }
#endif

// What the surfaces leave of Gaussian g (mean mc relative to cam_o) along the pixel ray d, whose
// filtered segment is centred at tc with half support half_len, given the pixel ray's own surface
// distance t0 (3.4e38: none) and plane pix: (the fraction of it in front of the surface under
// it, the ray's end). The fraction is its unfiltered mass on the camera's side of that plane
// (its profile along the normal cut at its centre's height over the plane: exact for a kernel
// within a pixel, whatever the slope); the ray ends half a support behind the
// pixel's surface (plus the depth the pixel's plane spans between the ray and the Gaussian: the
// same surface never cuts twice), or at it where no surface lies under the Gaussian (beside a
// silhouette).
vec2 gauss_clip(Gauss g, float t0, vec4 pix, vec3 d, vec3 mc, float tc, float half_len) {
    if (!use_clip) return vec2(1.0, 3.4e38);
    vec4 pl = surface_at(mc);
    bool under = dot(pl.xyz, pl.xyz) > 0.0;
    float f = 1.0, hi = 3.4e38;
    if (under) {
        vec3 s = vec3(g.c0.w, g.c1.w, g.c2.w);
        s = max(s, vec3(1e-7 * max(s.x, max(s.y, s.z))));
        // its std dev along the plane's normal and its centre's height over the plane
        float sn = max(length(s * (pl.xyz * mat3(g.c0.xyz, g.c1.xyz, g.c2.xyz))), 1e-30);
        float h = rc * sn, k = 0.70710678 / sn, delta = dot(pl.xyz, mc) - pl.w;
        float z = erf_s(h * k);
        f = clamp(0.5 * (erf_s(clamp(delta, -h, h) * k) + z) / max(z, 1e-30), 0.0, 1.0);
    }
    if (t0 < 1e38) {
        vec3 lat = mc - dot(mc, d) * d;
        float spread = dot(pix.xyz, pix.xyz) > 0.0 ?
                       abs(dot(pix.xyz, lat)) / max(-dot(pix.xyz, d), 0.1) : 0.0;
        hi = under ? t0 + half_len + spread : t0;
    }
    return vec2(f, hi);
}
// One truncated Gaussian along o + t d (|d| = 1), t >= 0: the closed form of docs/MODEL.md s3 in
// the Gaussian's whitened frame, exponent by Lagrange's identity |o' x d'|^2 / |d'|^2.
struct Seg { float tc; float sig; float half_len; float line; float tmin; float tmax; };
// centre, width, support, mass, the part of the ray that counts (gauss_clip; else [0, 3.4e38])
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
    r.tmin = 0.0;
    r.tmax = 3.4e38;
    return r;
}
Seg gauss_seg(Gauss g, vec3 o, vec3 d, float cscale, vec2 kk) {   // kernel_footprint's factors
    vec3 s = filtered_scale(g, kk);
    mat3 R = mat3(g.c0.xyz, g.c1.xyz, g.c2.xyz);
    return seg_whitened(((o - g.mean_mass.xyz) * R) / s, (d * R) / s,
                        g.mean_mass.w * cscale, s.x * s.y * s.z);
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
struct KEval { vec3 C; float alpha; float tau; float t; float e2; float te; vec3 ce; };  // ce: colour at e2

// From the kernel's Gaussians along the ray (sg) and their colours. ns = 0: analytic, exact
// opacity 1 - exp(-sum tau_g), colour the extinction-weighted mean. ns > 0: Eq. 10, ns
// midpoint slices of the kernel's ray segment composited front to back; a Gaussian thinner
// than a slice (a sheet) is one sample at the ray-sheet crossing.
KEval kernel_from_segs(Seg sg[KG], vec3 col[KG]) {
    KEval e = KEval(vec3(0.0), 0.0, 0.0, 0.0, 3.4e38, 0.0, vec3(0.0));
    float ttau = 0.0, lo = 3.4e38, hi = -3.4e38;
    vec3 ctau = vec3(0.0);
    for (int i = 0; i < KG; ++i) {
        Seg r = sg[i];
        if (r.half_len < 0.0 || !(r.line > 0.0)) continue;
        float e2 = rc * rc - (r.half_len / r.sig) * (r.half_len / r.sig);
        if (e2 < e.e2 && r.tc > r.tmin && r.tc < r.tmax) { e.e2 = e2; e.te = r.tc; e.ce = col[i]; }
        float tau = seg_tau(r, r.tmin, r.tmax);
        e.tau += tau;
        ttau += tau * r.tc;
        ctau += tau * col[i];
        if (tau > 0.0) {
            lo = min(lo, max(r.tc - r.half_len, r.tmin));
            hi = max(hi, min(r.tc + r.half_len, r.tmax));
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
                ti = (sg[i].tc >= a && sg[i].tc < b) ? seg_tau(sg[i], sg[i].tmin, sg[i].tmax) : 0.0;
            } else {                                   // point sample of the extinction
                float x = (tm - sg[i].tc) / sg[i].sig;
                ti = abs(tm - sg[i].tc) < sg[i].half_len && tm < sg[i].tmax && tm > sg[i].tmin ?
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
KEval kernel_eval(int k, vec3 o, vec3 d, vec2 p) {    // p: image point of the ray (box)
    Seg sg[KG];
    vec3 col[KG];
    float cs[KG];
    vec2 kk[KG];
    kernel_footprint_get(k, cs, kk);
    float t0 = clip_tmax();
    vec4 pix = pixel_plane();
    for (int i = 0; i < KG; ++i) {
        Gauss g = gs[k * KG + i];
        sg[i] = gauss_seg(g, o, d, cs[i], kk[i]);
        vec2 cl = gauss_clip(g, t0, pix, d, g.mean_mass.xyz - o, sg[i].tc, sg[i].half_len);
        sg[i].line *= cl.x;
        sg[i].tmax = cl.y;
        sg[i].line *= box_factor(p, screen_footprint(g));
        col[i] = g.mean_mass.w > 0.0 ? g.colour.rgb : vec3(0.0);
    }
    return kernel_from_segs(sg, col);
}

// Depth mapped to [0, 1] for depth tests: log scale over [1e-6, 1e6] (24-bit buffer:
// relative depth resolution 1.6e-6 at any distance).
float log_depth(float t) { return clamp((log(max(t, 1e-6)) + 13.815511) / 27.631021, 0.0, 1.0); }
