#version 430
// Test probe: the GLSL hash on given inputs (tests/test_realtime_gpu_impulses.py).
#include "hashing.glsl"
layout(local_size_x = 1) in;
layout(std430, binding = 0) readonly buffer In { uvec4 args[]; };   // (op, a, b, c) + seed in .w of next
layout(std430, binding = 1) writeonly buffer Out { uint res[]; };
uniform int n_items;
uniform int groups_x;
void main() {
    int i = int(gl_GlobalInvocationID.x);
    if (i >= n_items) return;
    uvec4 a = args[2 * i], b = args[2 * i + 1];
    if (a.x == 0u) res[i] = pcg(a.y);
    else if (a.x == 1u) res[i] = cell_key(ivec3(int(a.y), int(a.z), int(a.w)), b.x);
    else if (a.x == 2u) res[i] = rand_u32(a.y, a.z);
    else res[i] = layer_key(a.y, a.z);
}
