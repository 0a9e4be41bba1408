#version 430
// Cells -> kept impulses: the GLSL port of mi_shellnoise/model/impulses.py (its docstring is
// the spec, steps 1-2; stream counters in brackets there). Integer parts (hash, count,
// candidate numbering) are bit-identical; float parts are float32 in cell-local coordinates.
// One invocation per cell; kept impulses are appended with an atomic counter (so the buffer
// order is not the numpy order: (cell, candidate) in id.xy is each impulse's identity).
#include "hashing.glsl"
layout(local_size_x = 64) in;

// The cell record of mi_shellnoise/layout.py (CELL_SLOTS; CELL_RECORD_VEC4 vec4):
// f: d, bend, spin, cut.w; (P.w, N.w, T.w): cut.xyz (the open-boundary cut, zeros: none)
struct Cell { ivec4 ijk; vec4 P; vec4 N; vec4 T; vec4 f; vec4 scale; vec4 tint; };
struct Imp { vec4 pos_w; vec4 c0; vec4 c1; vec4 c2; vec4 tint; uvec4 id; };   // c_i: frame col, s_i
layout(std430, binding = 3) readonly buffer CellBuf { Cell cells[]; };
layout(std430, binding = 4) writeonly buffer ImpBuf { Imp imps[]; };
layout(std430, binding = 5) buffer CountBuf { uint n_kept; };
layout(std430, binding = 6) readonly buffer ProfBuf { float profile[]; };

uniform int n_items;
uniform int groups_x;
uniform uint capacity;
uniform float h;
uniform uint seed;
uniform vec2 height_rng, weight_rng;
uniform float spin_jitter, bend_jitter, scale_jitter, tiles;
uniform ivec2 prof_size;            // (W, H)
uniform ivec3 anchor_cell;          // positions are written relative to this cell's corner
uniform uint count_table[MAX_CANDIDATES];   // impulses.count_table: count = #{k: table[k] <= u}

float u_(uint key, uint j, uint slot) { return rand01(rand_u32(key, 1u + 16u * j + slot)); }

void main() {
    int c = int(gl_GlobalInvocationID.x + gl_GlobalInvocationID.y * uint(groups_x) * 64u);
    if (c >= n_items) return;
    Cell cl = cells[c];
    uint key = layer_key(cell_key(cl.ijk.xyz, seed), uint(cl.ijk.w));   // ijk.w: the layer
    uint u0 = rand_u32(key, 0u);
    uint n = 0u;
    for (int k = 0; k < MAX_CANDIDATES; ++k) n += count_table[k] <= u0 ? 1u : 0u;
    vec3 N = cl.N.xyz, T = cl.T.xyz, B = cross(N, T);
    vec3 centre = vec3(0.5 * h);
    vec3 c0 = centre - dot(centre - cl.P.xyz, N) * N;
    float L = sqrt(3.0) * h;
    for (uint j = 0u; j < n; ++j) {
        float a = u_(key, j, 0u), b = u_(key, j, 1u);
        float hgt = height_rng.x + (height_rng.y - height_rng.x) * u_(key, j, 2u);
        vec3 p0 = c0 + (L * (a - 0.5)) * T + (L * (b - 0.5)) * B;
        vec3 loc = p0 + hgt * N;
        if (any(lessThan(loc, vec3(0.0))) || any(greaterThanEqual(loc, vec3(h)))) continue;
        if (dot(p0, vec3(cl.P.w, cl.N.w, cl.T.w)) > cl.f.w) continue;   // open boundary
        vec2 uv = vec2(a - 0.5, b - 0.5) * (sqrt(3.0) * tiles) + 0.5;
        uv -= floor(uv);
        int ix = min(int(floor(uv.x * float(prof_size.x))), prof_size.x - 1);
        int iy = min(int(floor(uv.y * float(prof_size.y))), prof_size.y - 1);
        float dens = cl.f.x * profile[iy * prof_size.x + ix];
        if (!(u_(key, j, 3u) < dens)) continue;
        float w = weight_rng.x + (weight_rng.y - weight_rng.x) * u_(key, j, 4u);
        float spin = cl.f.z + spin_jitter * (2.0 * u_(key, j, 5u) - 1.0);
        float bend = cl.f.y + bend_jitter * (2.0 * u_(key, j, 6u) - 1.0);
        vec3 s = cl.scale.xyz * (1.0 + scale_jitter * (2.0 * u_(key, j, 7u) - 1.0));
        float cb = cos(bend), sb = sin(bend), cs = cos(spin), ss = sin(spin);
        mat3 Ry = mat3(cb, 0.0, -sb, 0.0, 1.0, 0.0, sb, 0.0, cb);     // columns
        mat3 Rz = mat3(cs, ss, 0.0, -ss, cs, 0.0, 0.0, 0.0, 1.0);
        mat3 F = mat3(T, B, N) * Ry * Rz;
        uint slot = atomicAdd(n_kept, 1u);
        if (slot >= capacity) continue;              // counted: the host grows and reruns
        imps[slot].pos_w = vec4(vec3(cl.ijk.xyz - anchor_cell) * h + loc, w);
        imps[slot].c0 = vec4(F[0], s.x);
        imps[slot].c1 = vec4(F[1], s.y);
        imps[slot].c2 = vec4(F[2], s.z);
        imps[slot].tint = vec4(cl.tint.rgb, 0.0);
        imps[slot].id = uvec4(uint(c), j, 0u, 0u);
    }
}
