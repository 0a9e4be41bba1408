#version 430
// Per-pixel ray marching through the cells (paper Eq. 7-9), with the exact closed forms: one
// invocation per pixel marches the global lattice of bins [t_k - step/2, t_k + step/2],
// t_k = (k + 1/2) step, along its ray. Each bin's optical depth is the exact integral of the
// Gaussians of the bin's cell list (those whose filtered support reaches the cell) over the
// bin (erf of the closed form, common.glsl Seg: a sheet thinner than a bin is taken whole, never
// stepped over), its colour their tau-weighted mean, and the bins are composited front to back
// (Eq. 9 with alpha = 1 - exp(-tau_bin)), until the ray leaves the grid or its transmittance is
// at most t_stop. The Gaussians are the splatting methods' filtered ones (the pixel footprint of
// footprint.comp: mass and moment factors, the box's shape below 0.7 px), so one ray per pixel
// integrates each kernel over its pixel as they do, and only the order inside a bin is lost.
//
// Work is organised in segments: up to 8 consecutive bins of one cell, for which each Gaussian
// of the cell's list is read once (two vec4 lanes of bins). The march is one flat loop whose
// iteration is one unit of work (start a segment or skip an empty cell, one Gaussian of the
// list for the segment's bins, composite the segment), at most `budget` iterations per
// dispatch; the ray's state (radiance, transmittance, first bin of the segment, next list
// entry) lives in two images, so the host dispatches again until no ray is left. A pass ends
// before a segment whose list does not fit in what is left of its budget, unless `split`
// (lists longer than a whole budget), where the segment's partial sums go to `partial`. A
// driver that stops loops early (llvmpipe stops all loops of an invocation after 65535
// iterations in all, silently) costs passes, never bins: the state is consistent after every
// iteration, and such rays are counted (`cut`). No other loop: llvmpipe counts every loop's
// iterations against that limit, so a segment's bins are written out as vec4 lanes.
layout(local_size_x = 8, local_size_y = 8) in;
#include "common.glsl"

layout(std430, binding = 8) readonly buffer StartBuf { uint cell_start[]; };
layout(std430, binding = 9) readonly buffer ListBuf { uint entries[]; };
// per Gaussian: (unused, the squared radius of its filtered support)
layout(std430, binding = 10) readonly buffer PadBuf { vec2 pad_r2[]; };
layout(std430, binding = 11) buffer CountBuf { uint remaining; uint cut; uint cut_min; uint spare; };
layout(std430, binding = 12) buffer PartBuf { vec4 partial[]; };   // split: 8 vec4 per pixel
layout(rgba32f, binding = 0) uniform image2D acc_img;     // L.rgb, T
layout(rgba32ui, binding = 1) uniform uimage2D pos_img;   // k, next list entry, done, iterations
uniform vec3 grid_lo;
uniform float grid_c;            // cell side
uniform ivec3 grid_dims;
uniform float step_len;          // bin length (world)
uniform float t_stop;            // stop when the transmittance falls to this
uniform int budget;              // loop iterations per dispatch
uniform int first;               // 1: start the rays, 0: resume them
uniform int split;               // 1: a segment may span passes (partial sums in `partial`)
uniform float reach;             // the largest Gaussian's filtered half support
// opaque surfaces in front of the noise (realtime/lighting.py): each Gaussian stops at the
// surface under it, the pixel's surface behind it (common.glsl gauss_clip), as in the
// splatting methods

vec4 erf4(vec4 x) {              // erf_s on four lanes (common.glsl)
    vec4 a = abs(x), t = 1.0 / (1.0 + 0.3275911 * a);
    vec4 p = t * (0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027
             + t * 1.061405429))));
    return sign(x) * (1.0 - p * exp(-a * a));
}

void composite(inout vec3 L, inout float T, float tau, vec3 ctau) {
    if (tau > 0.0) {
        float al = opacity(min(tau, TAU_CAP));
        L += T * al * ctau / tau;
        T *= 1.0 - al;
    }
}

void main() {
    ivec2 px = ivec2(gl_GlobalInvocationID.xy);
    if (px.x >= int(viewport.x) || px.y >= int(viewport.y)) return;
    ivec2 ip = ivec2(px.x, int(viewport.y) - 1 - px.y);        // GL rows: bottom first
    int pix = ip.y * int(viewport.x) + ip.x;
    vec2 p_img = vec2(px) + 0.5;                                // image point (the box)
    vec3 o = cam_o, d = ray_dir(p_img);
    vec3 inv = vec3(abs(d.x) > 1e-30 ? 1.0 / d.x : 1e30, abs(d.y) > 1e-30 ? 1.0 / d.y : 1e30,
                    abs(d.z) > 1e-30 ? 1.0 / d.z : 1e30);
    vec3 hi = grid_lo + vec3(grid_dims) * grid_c;
    vec3 ta = (grid_lo - o) * inv, tb = (hi - o) * inv;
    vec3 tn = min(ta, tb), tf = max(ta, tb);
    float t_enter = max(max(max(tn.x, tn.y), tn.z), 0.0), t_exit = min(min(tf.x, tf.y), tf.z);
    float t0 = use_clip ? texelFetch(clip_tex, ip, 0).r : 3.4e38;
    vec4 plane = use_clip ? texelFetch(plane_tex, ip * clip_sub + clip_sub / 2, 0) : vec4(0.0);
    // the deepest a Gaussian's cut reaches (gauss_clip): half the largest support and the
    // depth the pixel's plane spans over a few pixels (slope <= 10) behind the pixel's surface
    if (t0 < 1e38) t_exit = min(t_exit, t0 * (1.0 + 60.0 * cam_tan / viewport.y) + reach);

    vec3 L;
    float T;
    uint k, e, iters = 0u;       // iters: loop iterations of the passes before (Work)
    bool done;
    // the segment's sums: optical depth of bins 0-3 / 4-7 and their colour-weighted sums
    vec4 ex0 = vec4(0.0), ex1 = vec4(0.0), r0 = vec4(0.0), r1 = vec4(0.0), g0 = vec4(0.0),
         g1 = vec4(0.0), b0 = vec4(0.0), b1 = vec4(0.0);
    if (first != 0) {
        L = vec3(0.0); T = 1.0; e = 0u;
        done = !(t_enter < t_exit);
        k = done ? 0u : uint(max(floor(t_enter / step_len), 0.0));    // the bin holding t_enter
    } else {
        uvec4 ps = imageLoad(pos_img, ip);
        if (ps.z != 0u) return;
        vec4 ac = imageLoad(acc_img, ip);
        L = ac.rgb; T = ac.a; k = ps.x; e = ps.y; iters = ps.w;
        done = false;
        if (e > 0u) {            // only with split: the segment's sums so far
            ex0 = partial[8 * pix]; ex1 = partial[8 * pix + 1]; r0 = partial[8 * pix + 2];
            r1 = partial[8 * pix + 3]; g0 = partial[8 * pix + 4]; g1 = partial[8 * pix + 5];
            b0 = partial[8 * pix + 6]; b1 = partial[8 * pix + 7];
        }
    }
    const vec4 I0 = vec4(0.0, 1.0, 2.0, 3.0), I1 = vec4(4.0, 5.0, 6.0, 7.0);
    uint a = 0u, b = 0u;
    float ns = 0.0;              // bins in the segment (1 to 8)
    bool have = false;           // a, b, ns describe the segment that starts at bin k
    bool yielded = false;        // the pass ended before a segment that did not fit
    int it = 0;
    for (; it < budget && !done; ++it) {
        float tb0 = float(k) * step_len;                 // the segment's first bin starts here
        if (!have) {
            if (tb0 >= t_exit || T <= t_stop) { done = true; break; }
            vec3 x = o + (tb0 + 0.5 * step_len) * d;
            ivec3 cell = clamp(ivec3(floor((x - grid_lo) / grid_c)), ivec3(0), grid_dims - 1);
            int ci = (cell.z * grid_dims.y + cell.y) * grid_dims.x + cell.x;
            vec3 clo = grid_lo + vec3(cell) * grid_c;
            vec3 cf = max((clo - o) * inv, (clo + grid_c - o) * inv);
            float t_out = min(min(min(cf.x, cf.y), cf.z), t_exit);
            float kn = ceil(t_out / step_len - 0.5);        // first bin centred past the cell
            a = cell_start[ci];
            b = cell_start[ci + 1];
            if (b == a) {        // empty cell: jump past it
                k = kn > float(k) + 1.0 ? uint(min(kn, 16777216.0)) : k + 1u;
                continue;
            }
            ns = clamp(kn - float(k), 1.0, 8.0);
            if (split == 0 && it > 0 && int(b - a) + 1 > budget - it) {
                yielded = true;  // the next pass starts with this segment
                break;
            }
            have = true;
        }
        if (a + e < b) {         // one Gaussian of the list: its optical depth in each bin
            uint gi = entries[a + e];
            ++e;
            vec4 mm = gs[gi].mean_mass;
            float half_seg = 0.5 * ns * step_len;
            vec3 dx = o + (tb0 + half_seg) * d - mm.xyz;      // from the segment's middle
            float rr = sqrt(pad_r2[gi].y) + half_seg;
            if (!(dot(dx, dx) < rr * rr)) continue;           // its support misses the segment
            Gauss g = gs[gi];
            vec4 f = fp_ready ? fps[gi] : vec4(1.0);          // the pixel footprint's factors
            Seg sg = gauss_seg(g, o, d, f.x, f.yz);
            if (sg.half_len < 0.0 || !(sg.line > 0.0)) continue;
            sg.line *= box_factor(p_img, screen_footprint(g));
            vec2 cl = gauss_clip(g, t0, plane, d, mm.xyz - o, sg.tc, sg.half_len);
            sg.line *= cl.x;
            // the closed form's erf at the bins' boundaries, clamped to the (clipped) support
            float lo_c = -sg.half_len, hi_c = min(sg.half_len, cl.y - sg.tc);
            if (!(hi_c > lo_c)) continue;
            float kq = 1.0 / (sg.sig * 1.41421356), base = tb0 - sg.tc;
            vec4 u0 = erf4(clamp(base + I0 * step_len, lo_c, hi_c) * kq);
            vec4 u1 = erf4(clamp(base + (I0 + 1.0) * step_len, lo_c, hi_c) * kq);
            vec4 v = min(0.5 * sg.line * (u1 - u0), vec4(TAU_CAP)) * vec4(lessThan(I0, vec4(ns)));
            ex0 += v; r0 += v * g.colour.r; g0 += v * g.colour.g; b0 += v * g.colour.b;
            if (ns > 4.0) {
                u0 = erf4(clamp(base + I1 * step_len, lo_c, hi_c) * kq);
                u1 = erf4(clamp(base + (I1 + 1.0) * step_len, lo_c, hi_c) * kq);
                v = min(0.5 * sg.line * (u1 - u0), vec4(TAU_CAP)) * vec4(lessThan(I1, vec4(ns)));
                ex1 += v; r1 += v * g.colour.r; g1 += v * g.colour.g; b1 += v * g.colour.b;
            }
            continue;
        }
        // the segment's bins, front to back (written out: no loop, see the header)
        composite(L, T, ex0.x, vec3(r0.x, g0.x, b0.x));
        composite(L, T, ex0.y, vec3(r0.y, g0.y, b0.y));
        composite(L, T, ex0.z, vec3(r0.z, g0.z, b0.z));
        composite(L, T, ex0.w, vec3(r0.w, g0.w, b0.w));
        composite(L, T, ex1.x, vec3(r1.x, g1.x, b1.x));
        composite(L, T, ex1.y, vec3(r1.y, g1.y, b1.y));
        composite(L, T, ex1.z, vec3(r1.z, g1.z, b1.z));
        composite(L, T, ex1.w, vec3(r1.w, g1.w, b1.w));
        ex0 = ex1 = r0 = r1 = g0 = g1 = b0 = b1 = vec4(0.0);
        k += uint(ns);
        e = 0u;
        have = false;
    }
    if (!done) {
        atomicAdd(remaining, 1u);
        if (it < budget && !yielded) { atomicAdd(cut, 1u); atomicMin(cut_min, uint(it)); }
        if (split == 0) e = 0u;      // cut by the driver: the segment starts again
        if (e > 0u) {
            partial[8 * pix] = ex0; partial[8 * pix + 1] = ex1; partial[8 * pix + 2] = r0;
            partial[8 * pix + 3] = r1; partial[8 * pix + 4] = g0; partial[8 * pix + 5] = g1;
            partial[8 * pix + 6] = b0; partial[8 * pix + 7] = b1;
        }
    }
    imageStore(acc_img, ip, vec4(L, T));
    imageStore(pos_img, ip, uvec4(k, e, done ? 1u : 0u, iters + uint(it)));
}
