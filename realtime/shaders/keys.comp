#version 430
// Sort keys of the sorted method: minus the squared distance from the camera to each kernel's
// mass-weighted centre (ascending keys = back to front), values = kernel indices; the padding
// up to the sort's power of two gets +inf keys (sorted last, never drawn).
#include "common.glsl"
layout(local_size_x = 64) in;
layout(std430, binding = 2) writeonly buffer KeyBuf { float keys[]; };
layout(std430, binding = 1) writeonly buffer ValBuf { uint vals[]; };
uniform int n_items;       // padded count
uniform int n_kernels;
uniform int groups_x;

void main() {
    int k = int(gl_GlobalInvocationID.x + gl_GlobalInvocationID.y * uint(groups_x) * 64u);
    if (k >= n_items) return;
    vals[k] = uint(k);
    if (k >= n_kernels) { keys[k] = uintBitsToFloat(0x7f800000u); return; }
    vec3 c = vec3(0.0);
    float m = 0.0;
    for (int i = 0; i < group; ++i) {
        Gauss g = gs[k * group + i];
        float w = g.mean_mass.w + 1e-30;
        c += w * g.mean_mass.xyz;
        m += w;
    }
    vec3 v = c / m - cam_o;
    keys[k] = -dot(v, v);
}
