#version 430
// Test probe: common.glsl's erf and closed-form optical depth on given inputs
// (tests/test_realtime_glsl_probe.py), like hash_probe.comp for the hash.
#include "common.glsl"
layout(local_size_x = 1) in;
// mode 0: per item (x, u0, u1, -): out = (erf_s(x), erfc_pos(|x|), erf_diff(u0, u1), 0)
// mode 1: per item a ray (o, t0 | d, t1) against Gaussian gs[i]: out = (tau(t0, t1), t_c,
//         half-width of support, line mass) of gauss_seg + seg_tau
// mode 2: per item (x, y, -, -): out = (ein(x), ein_inv(y), ein_rc(x), ein_rc_inv(y)), the pixel
//         footprint's functions (realtime/footprint.py is their float64 twin)
// mode 3: per item (tau0, sx, sy, -): out = (box_scale(tau0, (sx, sy)), 0, 0, 0), the box table
// mode 4: per item (x, y, tau0, -): out = (kappa(x), ein_f1(x).y, moment_peak(y, tau0)), the
//         moment-matched filter's functions
layout(std430, binding = 1) readonly buffer In { vec4 args[]; };
layout(std430, binding = 2) writeonly buffer Out { vec4 res[]; };
uniform int mode;
uniform int n_items;
void main() {
    int i = int(gl_GlobalInvocationID.x);
    if (i >= n_items) return;
    if (mode == 0) {
        vec4 a = args[i];
        res[i] = vec4(erf_s(a.x), erfc_pos(abs(a.x)), erf_diff(a.y, a.z), 0.0);
    } else if (mode == 2) {
        vec4 a = args[i];
        res[i] = vec4(ein(a.x), ein_inv(a.y), ein_rc(a.x), ein_rc_inv(a.y));
    } else if (mode == 4) {
        vec4 a = args[i];
        float U = 0.5 * rc * rc, q = exp(-U), K = mass_in_rc() / (1.0 - q), k0n = 1.0 - U * q / (1.0 - q);
        res[i] = vec4(kappa_of(trunc_moments(a.x, U, q, K), a.x, k0n), ein_f1(a.x).y,
                      moment_peak(a.y, a.z, U, q, K, k0n));
    } else if (mode == 3) {
        vec4 a = args[i];
        res[i] = vec4(box_scale(a.x, a.yz), 0.0, 0.0, 0.0);
    } else {
        vec4 a = args[2 * i], b = args[2 * i + 1];
        Seg s = gauss_seg(gs[i], a.xyz, b.xyz, 1.0, vec2(1.0));
        res[i] = vec4(seg_tau(s, a.w, b.w), s.tc, s.half_len, s.line);
    }
}
