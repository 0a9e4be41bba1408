#version 430
// Per-frame pre-pass: kernel_footprint (common.glsl) once per kernel, its mass factors and
// moment-matching factors per Gaussian into fp_out[] = (c, kappa0, kappa1, 0). splat.vert
// (four corners per kernel) and oit_composite.frag (per pixel) read them instead of solving
// them again (Renderer.footprint_pass; the uniforms are the drawing program's own).
#define FOOTPRINT_PASS
#include "common.glsl"
layout(local_size_x = 64) in;
layout(std430, binding = 13) writeonly buffer FpOut { vec4 fp_out[]; };
uniform int n_items;       // kernels
uniform int groups_x;
void main() {
    int k = int(gl_GlobalInvocationID.x + gl_GlobalInvocationID.y * uint(groups_x) * 64u);
    if (k >= n_items) return;
    float cs[KG];
    vec2 kk[KG];
    kernel_footprint(k, cs, kk);
    for (int i = 0; i < KG; ++i) fp_out[k * KG + i] = vec4(cs[i], kk[i], 0.0);
}
