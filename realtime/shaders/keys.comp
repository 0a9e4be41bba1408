#version 430
// Sort keys of the sorted method: squared distance from the camera to each kernel's
// mass-weighted centre (back to front = descending).
#include "common.glsl"
layout(local_size_x = 64) in;
layout(std430, binding = 2) writeonly buffer KeyBuf { float keys[]; };
uniform int n_items;
uniform int groups_x;

void main() {
    int k = int(gl_GlobalInvocationID.x + gl_GlobalInvocationID.y * uint(groups_x) * 64u);
    if (k >= n_items) return;
    vec3 c = vec3(0.0);
    float m = 0.0;
    for (int i = 0; i < group; ++i) {
        Gauss g = gs[k * group + i];
        float w = g.mean_mass.w + 1e-30;
        c += w * g.mean_mass.xyz;
        m += w;
    }
    vec3 v = c / m - cam_o;
    keys[k] = dot(v, v);
}
