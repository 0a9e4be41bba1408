#version 430
#define FRAGMENT
// Opacity shadow map accumulation: the optical depth of this kernel along the light ray
// through the texel, up to each layer boundary s_start + (j+1) dz, in closed form (the same
// truncated-Gaussian line integral as every splatting method: common.glsl seg_tau). Additive
// blending sums the kernels: the map holds the exact optical depth of the texel-filtered noise
// along each texel's light ray at the layer boundaries.
#include "common.glsl"
#ifndef OSM_LAYERS
#define OSM_LAYERS 16
#endif
uniform vec3 o_r, o_u, o_d;
uniform float o_sigma;
uniform float s_start, dz;     // light depth of the map's first plane, layer thickness
uniform int osm_pass;          // 0: accumulate (uniform layers), 1: first hit (MIN blending),
                               // 2: accumulate in layers from this texel's first hit (deep
                               //    opacity maps, Yuksel and Keyser 2008; the last layer open)
layout(binding = 2) uniform sampler2D first_hit;
flat in int v_kernel;
in vec2 v_uv;
layout(location = 0) out vec4 m0;
layout(location = 1) out vec4 m1;
layout(location = 2) out vec4 m2;
layout(location = 3) out vec4 m3;

void main() {
    vec3 o = v_uv.x * o_r + v_uv.y * o_u + s_start * o_d;     // on the plane s = s_start
    if (osm_pass == 1) {       // the light depth where the noise starts in this texel
        float front = 3.4e38;
        for (int i = 0; i < KG; ++i) {
            Gauss g = gs[v_kernel * KG + i];
            if (!(g.mean_mass.w > 0.0)) continue;
            vec3 s = sqrt(vec3(g.c0.w, g.c1.w, g.c2.w) * vec3(g.c0.w, g.c1.w, g.c2.w) + o_sigma * o_sigma);
            mat3 R = mat3(g.c0.xyz, g.c1.xyz, g.c2.xyz);
            Seg r = seg_whitened(((o - g.mean_mass.xyz) * R) / s, (o_d * R) / s, g.mean_mass.w,
                                 s.x * s.y * s.z);
            // one sigma before the centre, where a Gaussian worth shadowing has begun
            if (r.half_len >= 0.0 && seg_tau(r, -3.4e38, 3.4e38) > 1e-3) front = min(front, r.tc - r.sig);
        }
        m0 = vec4(front + s_start);
        m1 = m2 = m3 = vec4(0.0);
        return;
    }
    float start = osm_pass == 2 ? texelFetch(first_hit, ivec2(gl_FragCoord.xy), 0).r - s_start : 0.0;
    float tau[16];
    for (int j = 0; j < 16; ++j) tau[j] = 0.0;      // OSM_LAYERS <= 16 are used
    for (int i = 0; i < KG; ++i) {
        Gauss g = gs[v_kernel * KG + i];
        if (!(g.mean_mass.w > 0.0)) continue;
        vec3 s = sqrt(vec3(g.c0.w, g.c1.w, g.c2.w) * vec3(g.c0.w, g.c1.w, g.c2.w) + o_sigma * o_sigma);
        mat3 R = mat3(g.c0.xyz, g.c1.xyz, g.c2.xyz);
        Seg r = seg_whitened(((o - g.mean_mass.xyz) * R) / s, (o_d * R) / s, g.mean_mass.w,
                             s.x * s.y * s.z);
        if (r.half_len < 0.0) continue;
        // boundaries before the support add 0, after it the whole depth: one erf per boundary
        // that cuts the support (1 or 2 for kernels thinner than a layer)
        float full = seg_tau(r, -3.4e38, 3.4e38);
        for (int j = 0; j < OSM_LAYERS; ++j) {
            float b = (osm_pass == 2 && j == OSM_LAYERS - 1) ? 3.4e38 : start + float(j + 1) * dz - r.tc;
            tau[j] += b >= r.half_len ? full : (b <= -r.half_len ? 0.0 : seg_tau(r, -3.4e38, b + r.tc));
        }
    }
    m0 = vec4(tau[0], tau[1], tau[2], tau[3]);
    m1 = vec4(tau[4], tau[5], tau[6], tau[7]);
    m2 = vec4(tau[8], tau[9], tau[10], tau[11]);
    m3 = vec4(tau[12], tau[13], tau[14], tau[15]);
}
