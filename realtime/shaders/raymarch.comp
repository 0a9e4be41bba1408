#version 430
// Per-pixel ray marching through the cells (paper Eq. 7-9): the baseline the paper beats.
// One invocation per pixel marches the global lattice t_k = (k + 1/2) step along its ray,
// evaluates the noise at each sample from the list of Gaussians of the sample's cell (the
// Gaussians whose dilated support reaches the cell) and composites front to back with
// alpha = 1 - exp(-n_a step) (Eq. 9), until the ray leaves the grid or its transmittance is
// at most t_stop. Flat kernels are seen only through the low-pass thickness: "flat kernels
// need infinitely small steps".
//
// Work is organised in segments: up to 8 consecutive samples of one cell, for which each
// Gaussian of the cell's list is read once (two vec4 lanes of samples). The march is one flat
// loop whose iteration is one unit of work (start a segment or skip an empty cell, one
// Gaussian of the list for the segment's samples, composite the segment), at most `budget`
// iterations per dispatch; the ray's state (radiance, transmittance, first sample of the
// segment, next list entry) lives in two images, so the host dispatches again until no ray is
// left. A pass ends before a segment whose list does not fit in what is left of its budget,
// unless `split` (lists longer than a whole budget), where the segment's partial sums go to
// `partial`. A driver that stops loops early (llvmpipe stops all loops of an invocation after
// 65535 iterations in all, silently) costs passes, never samples: the state is consistent
// after every iteration, and such rays are counted (`cut`).
layout(local_size_x = 8, local_size_y = 8) in;
#include "common.glsl"

layout(std430, binding = 8) readonly buffer StartBuf { uint cell_start[]; };
layout(std430, binding = 9) readonly buffer ListBuf { uint entries[]; };
// per Gaussian: the filter sigma its lists were built with, the squared radius of its support
layout(std430, binding = 10) readonly buffer PadBuf { vec2 pad_r2[]; };
layout(std430, binding = 11) buffer CountBuf { uint remaining; uint cut; uint cut_min; uint spare; };
layout(std430, binding = 12) buffer PartBuf { vec4 partial[]; };   // split: 8 vec4 per pixel
layout(rgba32f, binding = 0) uniform image2D acc_img;     // L.rgb, T
layout(rgba32ui, binding = 1) uniform uimage2D pos_img;   // k, next list entry, done, iterations
uniform vec3 grid_lo;
uniform float grid_c;            // cell side
uniform ivec3 grid_dims;
uniform float step_len;          // march step (world length)
uniform float t_stop;            // stop when the transmittance falls to this
uniform int budget;              // loop iterations per dispatch
uniform int first;               // 1: start the rays, 0: resume them
uniform int split;               // 1: a segment may span passes (partial sums in `partial`)
// opaque surfaces in front of the noise (realtime/lighting.py): the ray ends at the distance
// of the surface its pixel sees (R32F at unit 15, GL rows), as common.glsl's clip_tmax
uniform bool use_clip;
layout(binding = 15) uniform sampler2D clip_tex;

void composite(inout vec3 L, inout float T, float ext, vec3 cext) {
    if (ext > 0.0) {
        float al = opacity(min(ext * step_len, TAU_CAP));
        L += T * al * cext / ext;
        T *= 1.0 - al;
    }
}

void main() {
    ivec2 px = ivec2(gl_GlobalInvocationID.xy);
    if (px.x >= int(viewport.x) || px.y >= int(viewport.y)) return;
    ivec2 ip = ivec2(px.x, int(viewport.y) - 1 - px.y);        // GL rows: bottom first
    int pix = ip.y * int(viewport.x) + ip.x;
    vec3 o = cam_o, d = ray_dir(vec2(px) + 0.5);
    vec3 inv = vec3(abs(d.x) > 1e-30 ? 1.0 / d.x : 1e30, abs(d.y) > 1e-30 ? 1.0 / d.y : 1e30,
                    abs(d.z) > 1e-30 ? 1.0 / d.z : 1e30);
    vec3 hi = grid_lo + vec3(grid_dims) * grid_c;
    vec3 ta = (grid_lo - o) * inv, tb = (hi - o) * inv;
    vec3 tn = min(ta, tb), tf = max(ta, tb);
    float t_enter = max(max(max(tn.x, tn.y), tn.z), 0.0), t_exit = min(min(tf.x, tf.y), tf.z);
    if (use_clip) t_exit = min(t_exit, texelFetch(clip_tex, ip, 0).r);

    vec3 L;
    float T;
    uint k, e, iters = 0u;       // iters: loop iterations of the passes before (Work)
    bool done;
    // the segment's sums: extinction of samples 0-3 / 4-7 and their colour-weighted sums
    vec4 ex0 = vec4(0.0), ex1 = vec4(0.0), r0 = vec4(0.0), r1 = vec4(0.0), g0 = vec4(0.0),
         g1 = vec4(0.0), b0 = vec4(0.0), b1 = vec4(0.0);
    if (first != 0) {
        L = vec3(0.0); T = 1.0; e = 0u;
        done = !(t_enter < t_exit);
        k = done ? 0u : uint(max(ceil(t_enter / step_len - 0.5), 0.0));   // first t_k >= t_enter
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
    float ns = 0.0;              // samples in the segment (1 to 8)
    bool have = false;           // a, b, ns describe the segment that starts at sample k
    bool yielded = false;        // the pass ended before a segment that did not fit
    int it = 0;
    for (; it < budget && !done; ++it) {
        float tk = (float(k) + 0.5) * step_len;
        if (!have) {
            if (tk >= t_exit || T <= t_stop) { done = true; break; }
            vec3 x = o + tk * d;
            ivec3 cell = clamp(ivec3(floor((x - grid_lo) / grid_c)), ivec3(0), grid_dims - 1);
            int ci = (cell.z * grid_dims.y + cell.y) * grid_dims.x + cell.x;
            vec3 clo = grid_lo + vec3(cell) * grid_c;
            vec3 cf = max((clo - o) * inv, (clo + grid_c - o) * inv);
            float t_out = min(min(min(cf.x, cf.y), cf.z), t_exit);
            float kn = ceil(t_out / step_len - 0.5);        // first sample past the cell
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
        if (a + e < b) {         // one Gaussian of the list for the segment's samples
            uint gi = entries[a + e];
            ++e;
            vec4 mm = gs[gi].mean_mass;
            vec2 pr = pad_r2[gi];
            float half_seg = 0.5 * (ns - 1.0) * step_len;
            vec3 dx = o + (tk + half_seg) * d - mm.xyz;       // from the segment's middle
            float rr = sqrt(pr.y) + half_seg;
            if (!(dot(dx, dx) < rr * rr)) continue;           // its support misses the segment
            Gauss g = gs[gi];
            vec3 s = vec3(g.c0.w, g.c1.w, g.c2.w);
            float sg = min(filter_sigma(mm.xyz), pr.x);
            s = sqrt(s * s + sg * sg);
            s = max(s, vec3(1e-7 * max(s.x, max(s.y, s.z))));
            mat3 R = mat3(g.c0.xyz, g.c1.xyz, g.c2.xyz);
            vec3 q = ((o + tk * d - mm.xyz) * R) / s;          // whitened sample 0
            vec3 qs = ((step_len * d) * R) / s;                // whitened step
            float norm = mm.w / (15.749609945722419 * s.x * s.y * s.z);   // (2 pi)^1.5
            vec4 qx = q.x + I0 * qs.x, qy = q.y + I0 * qs.y, qz = q.z + I0 * qs.z;
            vec4 r2 = qx * qx + qy * qy + qz * qz;
            vec4 v = norm * exp(-0.5 * min(r2, vec4(1e4)))
                     * vec4(lessThan(r2, vec4(rc * rc))) * vec4(lessThan(I0, vec4(ns)));
            ex0 += v; r0 += v * g.colour.r; g0 += v * g.colour.g; b0 += v * g.colour.b;
            if (ns > 4.0) {
                qx = q.x + I1 * qs.x; qy = q.y + I1 * qs.y; qz = q.z + I1 * qs.z;
                r2 = qx * qx + qy * qy + qz * qz;
                v = norm * exp(-0.5 * min(r2, vec4(1e4)))
                    * vec4(lessThan(r2, vec4(rc * rc))) * vec4(lessThan(I1, vec4(ns)));
                ex1 += v; r1 += v * g.colour.r; g1 += v * g.colour.g; b1 += v * g.colour.b;
            }
            continue;
        }
        // the segment's samples, front to back (written out: no loop, see the header)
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
