#version 430
#define FRAGMENT
// Weighted blended OIT accumulation (paper Eq. 11-12, McGuire and Bavoil 2013). Additive
// blending (ONE, ONE) on both float32 targets, so one blend state serves:
//   accum = (sum C_j w_j, sum alpha_j w_j)      aux = (sum tau_j, fragments, 0, 0)
// Revealage prod(1 - alpha_j) = exp(-sum tau_j): exact and order independent, accumulated as a
// sum of optical depths (no product of a million factors near 1; sums stay below 1e4 N).
// No fragment is discarded: the samples query counts exactly the fragments shaded.
#include "common.glsl"
#include "splat_in.glsl"

layout(location = 0) out vec4 accum;
layout(location = 1) out vec4 aux;
uniform int weight_fn;       // 0: constant (T = 1), 7/8/9/10: MB13 Eq. 7/8/9/10
uniform float depth_unit;    // world length of MB13's depth unit (its constants assume metres)
uniform float near, far;     // depth range of Eq. 10's d(z)
uniform bool use_skip;       // hybrid: leave out the closest kernel of each pixel
layout(binding = 0) uniform isampler2D closest_id;

float mb_weight(float z, float a) {
    z = abs(z) / depth_unit;
    if (weight_fn == 7) return a * clamp(10.0 / (1e-5 + pow(z / 5.0, 2.0) + pow(z / 200.0, 6.0)), 1e-2, 3e3);
    if (weight_fn == 8) return a * clamp(10.0 / (1e-5 + pow(z / 10.0, 3.0) + pow(z / 200.0, 6.0)), 1e-2, 3e3);
    if (weight_fn == 9) return a * clamp(0.03 / (1e-5 + pow(z / 200.0, 4.0)), 1e-2, 3e3);
    if (weight_fn == 10) {
        float dz = clamp((far / (far - near)) * (1.0 - near / max(z * depth_unit, near)), 0.0, 1.0);
        return a * max(1e-2, 3e3 * pow(1.0 - dz, 3.0));
    }
    return 1.0;
}

void main() {
    accum = vec4(0.0);
    aux = vec4(0.0, 1.0, 0.0, 0.0);
    if (use_skip && texelFetch(closest_id, ivec2(gl_FragCoord.xy), 0).r == v_kernel + 1) return;
    vec3 d = here_dir();
    KEval e = kernel_here();
    if (!(e.tau > 0.0)) return;
    float w = mb_weight(e.t * dot(d, cam_f), e.alpha);
    accum = vec4(e.C * w, e.alpha * w);
    aux.x = e.tau;
}
