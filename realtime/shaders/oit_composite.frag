#version 430
#define FRAGMENT
// WBOIT resolve (Eq. 12 with MB13's normalisation by sum alpha_j w_j):
//   L = (sum C w / sum alpha w) (1 - R) + R L_bg,   R = exp(-sum tau)
// Hybrid (Eq. 13): L = C_f + (1 - alpha_f) L_oit, the closest kernel f evaluated here.
#include "common.glsl"

layout(binding = 0) uniform sampler2D accum_tex;
layout(binding = 1) uniform sampler2D aux_tex;
layout(binding = 2) uniform isampler2D closest_id;
uniform vec3 background;
uniform bool hybrid;
out vec4 colour;

void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    vec4 acc = texelFetch(accum_tex, p, 0);
    float R = exp(-texelFetch(aux_tex, p, 0).x);
    vec3 avg = acc.a > 0.0 ? acc.rgb / acc.a : vec3(0.0);
    vec3 L = avg * (1.0 - R) + background * R;
    float T = R;
    if (hybrid) {
        int f = texelFetch(closest_id, p, 0).r - 1;
        if (f >= 0) {
            KEval e = kernel_eval(f, cam_o, frag_ray(), frag_pos());
            L = e.C + (1.0 - e.alpha) * L;
            T *= 1.0 - e.alpha;
        }
    }
    colour = vec4(L, 1.0 - T);
}
