#version 430
// Opacity shadow map of one light (realtime/lighting.py): one quad per kernel in the light's
// orthographic frame (sm_r, sm_u; light travelling along sm_d), the box of its Gaussians'
// truncated, texel-filtered ellipses (the moment-matched filter of the texel's box:
// common.glsl kernel_footprint with fp_ortho). Kernels are drawn in any order (additive).
#include "common.glsl"
uniform vec3 o_r, o_u, o_d;    // the light frame
uniform vec4 o_box;            // (u0, v0, 1/(u1-u0), 1/(v1-v0))
uniform float o_sigma;         // texel filter, world std dev
flat out int v_kernel;
out vec2 v_uv;                 // world (u, v) in the light plane

void main() {
    int k = gl_InstanceID;
    v_kernel = k;
    vec2 lo = vec2(3.4e38), hi = vec2(-3.4e38);
    float cs[KG];
    vec2 kk[KG];
    kernel_footprint_get(k, cs, kk);
    for (int i = 0; i < KG; ++i) {
        Gauss g = gs[k * KG + i];
        if (!(g.mean_mass.w > 0.0)) continue;
        vec3 s = filtered_scale(g, kk[i]);
        mat3 R = mat3(g.c0.xyz, g.c1.xyz, g.c2.xyz);
        vec3 ar = (o_r * R) * s, au = (o_u * R) * s;     // extent of R diag(s) along r, u
        vec2 c = vec2(dot(g.mean_mass.xyz, o_r), dot(g.mean_mass.xyz, o_u));
        vec2 h = rc * vec2(length(ar), length(au));
        lo = min(lo, c - h);
        hi = max(hi, c + h);
    }
    if (!(hi.x >= lo.x)) { gl_Position = vec4(-2.0, -2.0, 0.0, 1.0); return; }
    vec2 p = vec2((gl_VertexID & 1) == 0 ? lo.x : hi.x, (gl_VertexID & 2) == 0 ? lo.y : hi.y);
    v_uv = p;
    vec2 ndc = ((p - o_box.xy) * o_box.zw) * 2.0 - 1.0;
    // grow by a texel so that a sub-texel kernel still covers its texel centre
    gl_Position = vec4(clamp(ndc, -4.0, 4.0), 0.0, 1.0);
}
