#version 430
#define FRAGMENT
// Per-pixel ray marching through the cells (paper Eq. 7-9): the baseline the paper beats.
// The ray walks a uniform grid (Amanatides-Woo DDA); in each non-empty cell it samples the
// global lattice t_k = (k + 1/2) step (so neighbouring cells never sample twice), evaluates
// the noise from the cell's list of Gaussians (the cell's and its neighbours' kernels that
// reach it) and composites front to back with alpha = 1 - exp(-n_a step) (Eq. 9). Flat kernels
// are seen only through the low-pass thickness: "flat kernels need infinitely small steps".
#include "common.glsl"

layout(std430, binding = 8) readonly buffer StartBuf { uint cell_start[]; };
layout(std430, binding = 9) readonly buffer ListBuf { uint entries[]; };
layout(std430, binding = 10) readonly buffer PadBuf { float pad[]; };  // filter sigma of the lists
uniform vec3 grid_lo;
uniform float grid_c;            // cell side
uniform ivec3 grid_dims;
uniform float step_len;          // march step (world length)
uniform float t_stop;            // stop when the transmittance falls below this
uniform int max_samples;
uniform vec3 background;
out vec4 colour;

void main() {
    vec3 o = cam_o, d = frag_ray();
    vec3 inv = vec3(abs(d.x) > 1e-30 ? 1.0 / d.x : 1e30, abs(d.y) > 1e-30 ? 1.0 / d.y : 1e30,
                    abs(d.z) > 1e-30 ? 1.0 / d.z : 1e30);
    vec3 hi = grid_lo + vec3(grid_dims) * grid_c;
    vec3 ta = (grid_lo - o) * inv, tb = (hi - o) * inv;
    vec3 tn = min(ta, tb), tf = max(ta, tb);
    float t = max(max(max(tn.x, tn.y), tn.z), 0.0), t_exit = min(min(min(tf.x, tf.y), tf.z), clip_tmax());
    vec3 L = vec3(0.0);
    float T = 1.0;
    int samples = 0;
    if (t < t_exit) {
        vec3 p = o + t * d;
        ivec3 cell = clamp(ivec3(floor((p - grid_lo) / grid_c)), ivec3(0), grid_dims - 1);
        ivec3 stp = ivec3(sign(d));
        vec3 nb = grid_lo + (vec3(cell) + vec3(greaterThan(stp, ivec3(0)))) * grid_c;
        vec3 tmax = vec3(stp.x != 0 ? (nb.x - o.x) * inv.x : 3.4e38,
                         stp.y != 0 ? (nb.y - o.y) * inv.y : 3.4e38,
                         stp.z != 0 ? (nb.z - o.z) * inv.z : 3.4e38);
        vec3 tdel = grid_c * abs(inv);
        for (int it = 0; it < 4 * (grid_dims.x + grid_dims.y + grid_dims.z) && T > t_stop; ++it) {
            float t_out = min(min(min(tmax.x, tmax.y), tmax.z), t_exit);
            int ci = (cell.z * grid_dims.y + cell.y) * grid_dims.x + cell.x;
            uint a = cell_start[ci], b = cell_start[ci + 1];
            if (b > a) {
                for (float k = ceil(t / step_len - 0.5); (k + 0.5) * step_len < t_out; k += 1.0) {
                    vec3 x = o + (k + 0.5) * step_len * d;
                    float ext = 0.0;
                    vec3 cext = vec3(0.0);
                    for (uint e = a; e < b; ++e) {
                        uint gi = entries[e];
                        Gauss g = gs[gi];
                        vec3 s = vec3(g.c0.w, g.c1.w, g.c2.w);
                        float sg = min(filter_sigma(g.mean_mass.xyz), pad[gi]);
                        s = sqrt(s * s + sg * sg);
                        s = max(s, vec3(1e-7 * max(s.x, max(s.y, s.z))));
                        vec3 q = ((x - g.mean_mass.xyz) * mat3(g.c0.xyz, g.c1.xyz, g.c2.xyz)) / s;
                        float r2 = dot(q, q);
                        if (r2 < rc * rc) {
                            float v = g.mean_mass.w * exp(-0.5 * r2)
                                      / (15.749609945722419 * s.x * s.y * s.z);   // (2 pi)^1.5
                            ext += v;
                            cext += v * g.colour.rgb;
                        }
                    }
                    if (ext > 0.0) {
                        float al = opacity(min(ext * step_len, TAU_CAP));
                        L += T * al * cext / ext;
                        T *= 1.0 - al;
                    }
                    if (++samples >= max_samples || T <= t_stop) break;
                }
            }
            if (samples >= max_samples || t_out >= t_exit) break;
            t = t_out;
            if (tmax.x <= tmax.y && tmax.x <= tmax.z) { cell.x += stp.x; tmax.x += tdel.x; }
            else if (tmax.y <= tmax.z) { cell.y += stp.y; tmax.y += tdel.y; }
            else { cell.z += stp.z; tmax.z += tdel.z; }
            if (any(lessThan(cell, ivec3(0))) || any(greaterThanEqual(cell, grid_dims))) break;
        }
    }
    colour = vec4(L + T * background, 1.0 - T);
}
