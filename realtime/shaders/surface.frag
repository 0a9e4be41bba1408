#version 430
#define FRAGMENT
// Shaded opaque surfaces: diffuse reflectance rho / pi times the light's irradiance, its
// shadows (noise opacity map x surface depth map) and the environment's SH irradiance
// (its occlusion soft-shadowed with env_shadows). Writes radiance and the distance along the
// camera ray; plane_only: the surface's plane instead (the triangle's own normal, from the
// position's derivatives, towards the camera, and c = n . (P - cam_o)), drawn at clip_sub x
// clip_sub the resolution: where the noise passes stop (common.glsl clip_tmax, gauss_range).
// Light-view mode writes depth only.
#include "common.glsl"
#include "lighting.glsl"
in vec3 v_pos;
in vec3 v_nrm;
in vec3 v_rho;
uniform bool light_view;
uniform bool plane_only;
uniform float normal_offset;   // shadow lookups from slightly above the surface (no acne)
layout(location = 0) out vec4 colour;
layout(location = 1) out float dist;

void main() {
    if (light_view) { colour = vec4(0.0); dist = 0.0; return; }
    vec3 n = normalize(v_nrm);
    vec3 view = normalize(v_pos - cam_o);
    if (plane_only) {
        vec3 ng = cross(dFdx(v_pos), dFdy(v_pos));
        ng = dot(ng, ng) > 0.0 ? normalize(ng) : n;
        if (dot(ng, view) > 0.0) ng = -ng;
        colour = vec4(ng, dot(ng, v_pos - cam_o));
        dist = 0.0;
        return;
    }
    if (dot(n, view) > 0.0) n = -n;                    // two-sided
    vec3 E = vec3(0.0);
    for (int l = 0; l < n_lights; ++l) {
        vec3 wl;
        float d;
        vec3 Li = light_at(l, v_pos, wl, d);
        float c = dot(n, wl);
        if (c > 0.0 && any(greaterThan(Li, vec3(0.0)))) {
            // the surfaces' map from above the surface (no acne), the noise's at the surface
            // itself: the offset (two texels) lifts it over fur shorter than that
            float V = l < n_shadowed ? noise_T(l, v_pos) * surface_V(l, lookup_point(v_pos, n, normal_offset, wl)) : 1.0;
            E += Li * c * V;
        }
    }
    if (has_env) {
        vec3 Ee = sh_eval(n, vec3(PI, 2.0 * PI / 3.0, PI / 4.0));
        if (n_env > 0) {                   // occlusion of the environment (env_shadows)
            float w[8];
            for (int k = 0; k < 8; ++k)
                w[k] = k < n_env ? max(dot(n, env_dir[k]), 0.0) * env_lum[k] : 0.0;
            // a per-pixel rotation of the taps (interleaved gradient noise): banding -> fine grain
            float jit = fract(52.9829189 * fract(dot(gl_FragCoord.xy, vec2(0.06711056, 0.00583715))));
            Ee *= env_visible_soft(v_pos, n, normal_offset, w, jit);
        }
        E += Ee;
    }
    colour = vec4(v_rho / PI * E, 1.0);
    dist = length(v_pos - cam_o);
}
