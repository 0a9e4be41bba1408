#version 430
#define FRAGMENT
// Opacity shadow map accumulation: the optical depth of this kernel along the light ray
// through the texel, up to each layer boundary s_start + (j+1) dz, in closed form (the same
// truncated-Gaussian line integral as every splatting method: common.glsl seg_tau). Additive
// blending sums the kernels. Each Gaussian is filtered by the texel's box as the camera's
// pixels filter it (the moment-matched filter keeps its texel-averaged opacity: common.glsl
// kernel_footprint with fp_ortho), so that the map's exp(-sum tau) is the texel's mean
// transmittance of kernels placed independently in it, not the transmittance of its mean optical
// depth (sparse fur: most light passes between strands; the mean depth's exp was up to 3x darker).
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
// the surfaces' light-view depth of this tile (drawn first), normalised by o_depth = (s_lo,
// 1 / (s_hi - s_lo)); o_tile = (the tile's first atlas column, texels per tile side)
layout(binding = 9) uniform sampler2D surf_light;
uniform vec2 o_depth;
uniform ivec2 o_tile;
uniform vec4 o_box;
flat in int v_kernel;
in vec2 v_uv;
layout(location = 0) out vec4 m0;
layout(location = 1) out vec4 m1;
layout(location = 2) out vec4 m2;
layout(location = 3) out vec4 m3;

// How far a Gaussian at mean mu is moved along the light into this texel: the surfaces' light
// depth here minus under it (a layer over a slanted surface keeps its height over it in every
// texel it reaches; 0 where either has no surface or they differ by more than 20 texels: another
// surface). lighting.glsl noise_T moves its lookups the same way.
float transport(vec3 mu) {
    float here = texelFetch(surf_light, ivec2(gl_FragCoord.xy), 0).r;
    vec2 px = vec2(float(o_tile.x), 0.0) + (vec2(dot(mu, o_r), dot(mu, o_u)) - o_box.xy) * o_box.zw * float(o_tile.y);
    float there = textureLod(surf_light, px / vec2(textureSize(surf_light, 0)), 0.0).r;
    float ds = (here - there) / o_depth.y;
    float texel = 1.0 / (o_box.z * float(o_tile.y));
    return here < 1.0 && there < 1.0 && abs(ds) <= 20.0 * texel ? ds : 0.0;
}

void main() {
    vec3 o = v_uv.x * o_r + v_uv.y * o_u + s_start * o_d;     // on the plane s = s_start
    float cs[KG];
    vec2 kk[KG];
    kernel_footprint_get(v_kernel, cs, kk);
    if (osm_pass == 1) {       // the light depth where the noise starts in this texel
        float front = 3.4e38;
        for (int i = 0; i < KG; ++i) {
            Gauss g = gs[v_kernel * KG + i];
            if (!(g.mean_mass.w > 0.0)) continue;
            vec3 s = filtered_scale(g, kk[i]);
            mat3 R = mat3(g.c0.xyz, g.c1.xyz, g.c2.xyz);
            Seg r = seg_whitened(((o - g.mean_mass.xyz) * R) / s, (o_d * R) / s,
                                 g.mean_mass.w * cs[i], s.x * s.y * s.z);
            // one sigma before the centre, where a Gaussian worth shadowing has begun
            if (r.half_len >= 0.0 && seg_tau(r, -3.4e38, 3.4e38) > 1e-3)
                front = min(front, r.tc + transport(g.mean_mass.xyz) - r.sig);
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
        vec3 s = filtered_scale(g, kk[i]);
        mat3 R = mat3(g.c0.xyz, g.c1.xyz, g.c2.xyz);
        Seg r = seg_whitened(((o - g.mean_mass.xyz) * R) / s, (o_d * R) / s,
                             g.mean_mass.w * cs[i], s.x * s.y * s.z);
        if (r.half_len < 0.0) continue;
        r.tc += transport(g.mean_mass.xyz);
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
