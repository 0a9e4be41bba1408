#version 430
// Per-Gaussian shading (realtime/lighting.py): each Gaussian's colour becomes the radiance it
// scatters towards the camera, so every realtime method composites lit Gaussians unchanged
// (the emission-absorption form of single scattering, paper Eq. 5 with E = scattered light):
//   L_i = albedo c_i [ sum_l E_l(mu_i) p(-w_l -> -v_i) V_l(mu_i) + A(v_i) ] + emission c_i
// evaluated once per Gaussian at its mean mu_i (v_i: camera ray to mu_i). V_l: opacity shadow
// map x surface shadow map; a sheet's own attenuation is replaced by the exact thin-slab
// factor of the reference (front- or back-lit). A: the environment's SH radiance through the
// phase (Funk-Hecke), times the fraction of env_shadows directions the maps let through.
#include "common.glsl"
#include "lighting.glsl"
layout(local_size_x = 64) in;
struct GaussOut { vec4 mean_mass; vec4 c0; vec4 c1; vec4 c2; vec4 colour; };
layout(std430, binding = 11) writeonly buffer LitBuf { GaussOut lit[]; };
uniform int n_items;
uniform int groups_x;
uniform vec3 albedo;
uniform float emission;
// phase_kind 3, hair: the far field of the fibre model (model/fibre.py, tabulated by lighting.py)
// at (sin theta_i, sin theta_o, dphi / pi) with wi towards the viewer, wo towards the light, per
// steradian, rgb (the pigment's absorption included); its albedo a(sin theta_i) for the
// environment term.
layout(binding = 0) uniform sampler3D hair_lut;
layout(binding = 1) uniform sampler2D hair_albedo;

vec3 hair_phase(vec3 wi, vec3 wo, vec3 t) {
    float si = clamp(dot(wi, t), -1.0, 1.0), so = clamp(dot(wo, t), -1.0, 1.0);
    vec3 pi_ = wi - si * t, po = wo - so * t;
    float li = length(pi_), lo = length(po);
    float c = (li > 1e-6 && lo > 1e-6) ? clamp(dot(pi_, po) / (li * lo), -1.0, 1.0) : 1.0;
    return texture(hair_lut, vec3(0.5 * si + 0.5, 0.5 * so + 0.5, acos(c) / PI)).rgb;
}

float centre_tau(Gauss g, vec3 d) {            // optical depth of the line through the mean
    vec3 s = max(vec3(g.c0.w, g.c1.w, g.c2.w), vec3(1e-7 * max(g.c0.w, max(g.c1.w, g.c2.w))));
    vec3 qd = (d * mat3(g.c0.xyz, g.c1.xyz, g.c2.xyz)) / s;
    float line = g.mean_mass.w / (2.0 * PI * length(qd) * s.x * s.y * s.z);
    return min(line * erf_s(rc / sqrt(2.0)), TAU_CAP);
}
float sheet_factor(float tc, float tl, bool front) {   // lit_integrator._sheet_factor
    float ec = opacity(tc);
    if (!(tc > 0.0)) return 1.0;
    if (front) return clamp(tc * opacity(tc + tl) / max((tc + tl) * ec, 1e-30), 0.0, 1.0);
    float diff = tc - tl;
    float f = abs(diff) < 1e-4 * tc ? tc * exp(-tc) : tc * (exp(-tl) - exp(-tc)) / diff;
    return clamp(f / max(ec, 1e-30), 0.0, 1.0);
}

void main() {
    uint i = gl_GlobalInvocationID.x + gl_GlobalInvocationID.y * uint(groups_x) * 64u;
    if (i >= uint(n_items)) return;
    Gauss g = gs[i];
    vec3 mu = g.mean_mass.xyz;
    vec3 v = normalize(mu - cam_o);                      // camera ray direction at mu
    vec3 sc = vec3(g.c0.w, g.c1.w, g.c2.w);
    vec3 axis = sc.x >= sc.y && sc.x >= sc.z ? g.c0.xyz : (sc.y >= sc.z ? g.c1.xyz : g.c2.xyz);
    bool sheet = g.colour.w > 0.5;
    float tc = sheet ? centre_tau(g, v) : 0.0;
    vec3 Ls = vec3(0.0);
    for (int l = 0; l < n_lights; ++l) {
        vec3 wl;
        float dist;
        vec3 E = light_at(l, mu, wl, dist);
        if (!any(greaterThan(E, vec3(0.0)))) continue;
        float V = shadow(l, mu);
        if (sheet && V > 0.0) {
            float tl = centre_tau(g, wl);
            vec3 n = g.c2.xyz;                           // the sheet's normal (scale 0 axis)
            V = min(V * exp(min(0.5 * tl, 80.0)), 1.0) * sheet_factor(tc, tl, dot(v, n) * dot(wl, n) < 0.0);
        }
        Ls += E * V * (phase_kind == 3 ? hair_phase(-v, wl, axis) : vec3(phase_eval(-wl, -v, axis)));
    }
    if (has_env) {
        vec3 k = phase_kind == 1 ? vec3(1.0, phase_g, phase_g * phase_g) : vec3(1.0, 0.0, 0.0);
        vec3 amb = sh_eval(v, k);
        if (phase_kind == 3)               // isotropic environment through the strand's albedo
            amb = sh_eval(v, vec3(1.0, 0.0, 0.0))
                  * texture(hair_albedo, vec2(0.5 * clamp(dot(-v, axis), -1.0, 1.0) + 0.5, 0.5)).rgb;
        if (n_env > 0) {                   // occlusion of the environment (env_shadows)
            float w[8], own[8];
            for (int k = 0; k < 8; ++k) {
                vec3 wk = env_dir[min(k, 7)];
                // a sheet's map holds its own slab at its mean (half of it, on average): undone,
                // as for the lights above
                own[k] = sheet && k < n_env ? exp(min(0.5 * centre_tau(g, wk), 80.0)) : 1.0;
                float p = phase_kind == 3 ? dot(hair_phase(-v, wk, axis), vec3(0.2126, 0.7152, 0.0722))
                                          : phase_eval(-wk, -v, axis);
                w[k] = k < n_env ? p * env_lum[k] : 0.0;
            }
            amb *= env_visible(mu, vec3(0.0), 0.0, w, own);
        }
        Ls += amb;
    }
    GaussOut o;
    o.mean_mass = g.mean_mass; o.c0 = g.c0; o.c1 = g.c1; o.c2 = g.c2;
    o.colour = vec4(g.colour.rgb * (albedo * Ls + emission), g.colour.w);
    lit[i] = o;
}
