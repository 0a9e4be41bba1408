#version 430
// Per-Gaussian shading (realtime/lighting.py): each Gaussian's colour becomes the radiance it
// scatters towards the camera, so every realtime method composites lit Gaussians unchanged
// (the emission-absorption form of single scattering, paper Eq. 5 with E = scattered light):
//   L_i = albedo c_i [ sum_l E_l(mu_i) p(-w_l -> -v_i) V_l(mu_i) + A(v_i) ] + emission c_i
// evaluated once per Gaussian at its mean mu_i (v_i: camera ray to mu_i). V_l: opacity shadow
// map x surface shadow map, the Gaussian's own share of the map (half its texel-filtered depth
// through the mean) taken out and replaced by its own attenuation averaged over where it
// scatters towards the camera (own_factor). A: the environment's SH radiance through the phase
// (Funk-Hecke), times the fraction of env_shadows directions the maps let through.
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
// Multiple scattering (multiple = true): the dual scattering approximation (Zinke, Yuksel, Weber,
// Keyser 2008) on the opacity maps. The maps give the optical depth tau between a Gaussian and a
// light; a strand crossed on the way has about this Gaussian's own depth tau_s along the light,
// so n = tau / tau_s strands lie in front (the front count). Each lets through e^-tau_s and
// scatters forward a_f of what it intercepts, so the light reaching the Gaussian directly or
// after forward scattering is T_f = (e^-tau_s + (1 - e^-tau_s) a_f)^n (global multiple
// scattering; single scattering keeps e^-tau of it). The part beyond e^-tau arrives spread
// about the light's direction and is scattered with the phase's mean (its lobes widened past
// their widths); the neighbourhood scatters back A_b = a_b a_f^2 / (1 - a_f^2)
// + a_b^3 a_f^2 / (1 - a_f^2)^3 of T_f (local multiple scattering, density factor d_b = 0.7)
// where strands lie around it, taken as the fraction 1 - e^-tau of the light they intercept
// (a lone Gaussian has no neighbourhood), also with the mean phase. a_f, a_b: hair, the fibre
// model's far field integrated over the forward and backward half of the azimuths (lighting.py,
// averaged over inclinations); other phases, the albedo times the forward fraction of the
// phase ((1 + g) / 2). A sheet's tau_s: twice its face-on depth (below).
uniform bool multiple;
uniform vec3 ms_af;              // hair: forward-scattering albedo of one strand (rgb)
uniform vec3 ms_ab;              // hair: back-scattering albedo
const float MS_DB = 0.7;
vec3 ms_light(float Tn, float tau_s, vec3 af, vec3 ab) {
    float tau = -log(clamp(Tn, 1e-30, 1.0)), ts = max(tau_s, 0.05), es = exp(-ts);
    vec3 Tf = exp(tau / ts * log(max(es + (1.0 - es) * af, vec3(1e-30))));
    vec3 af2 = af * af, q = max(1.0 - af2, vec3(1e-3));
    vec3 Ab = ab * af2 / q + ab * ab * ab * af2 / (q * q * q);
    return max(Tf - vec3(Tn), vec3(0.0)) + MS_DB * (1.0 - Tn) * Ab * Tf;
}

vec3 hair_phase(vec3 wi, vec3 wo, vec3 t) {
    float si = clamp(dot(wi, t), -1.0, 1.0), so = clamp(dot(wo, t), -1.0, 1.0);
    vec3 pi_ = wi - si * t, po = wo - so * t;
    float li = length(pi_), lo = length(po);
    float c = (li > 1e-6 && lo > 1e-6) ? clamp(dot(pi_, po) / (li * lo), -1.0, 1.0) : 1.0;
    return texture(hair_lut, vec3(0.5 * si + 0.5, 0.5 * so + 0.5, acos(c) / PI)).rgb;
}

// optical depth of the line through the mean along d, the scales dilated by sf (a shadow map's
// texel filter: the depth the map holds of this Gaussian; 0: its own)
float centre_tau(Gauss g, vec3 d, float sf) {
    vec3 s = vec3(g.c0.w, g.c1.w, g.c2.w);
    s = sqrt(s * s + sf * sf);
    s = max(s, vec3(1e-7 * max(s.x, max(s.y, s.z))));
    vec3 qd = (d * mat3(g.c0.xyz, g.c1.xyz, g.c2.xyz)) / s;
    float line = g.mean_mass.w / (2.0 * PI * length(qd) * s.x * s.y * s.z);
    return min(line * erf_s(rc / sqrt(2.0)), TAU_CAP);
}
// A Gaussian's own attenuation of the light reaching it, averaged over the light it scatters
// towards the camera, from tc and tl, its optical depths through the mean towards the camera and
// the light. Along a line at offset r across the Gaussian the optical depth is the centre's times
// u = exp(-r^2 / 2) (u uniform over the Gaussian's mass); the pixels composite each line's
// opacity 1 - exp(-tc u), so the factor is the mean over u of the light's attenuation there,
// weighted by that opacity. Sheet (lit_integrator._sheet_factor per line, the thin-slab limit):
//   front-lit (light on the camera's side)  tc (1 - g(tc + tl)) / ((tc + tl)(1 - g(tc))),
//   back-lit  tc (g(tl) - g(tc)) / ((tc - tl)(1 - g(tc))),   g(s) = (1 - e^-s) / s.
// Volume (the position along each line uniform in its optical depth): light entering from the
// camera's side  tc Ein(tc + tl) / ((tc + tl) Ein(tc)), from behind  tc (Ein(tc) - Ein(tl)) /
// ((tc - tl) Ein(tc)), mixed by (1 + cos) / 2 of the angle between the light and the camera
// (a Monte Carlo of an isotropic Gaussian: within 2.5 % at every angle for tc = tl <= 3, where
// the light at the mean alone, exp(-tl / 2), is 2.5x too dark at 3).
float g_of(float s) { return s < 1e-4 ? 1.0 - 0.5 * s : (1.0 - exp(-s)) / s; }
float own_factor(bool sheet, vec3 n, float tc, float tl, vec3 v, vec3 wl) {
    if (!(tc > 0.0)) return 1.0;
    float sum = tc + tl, diff = tc - tl;
    bool same = abs(diff) < 1e-3 * tc;
    if (sheet) {
        float den = max(1.0 - g_of(tc), 1e-30);
        if (dot(v, n) * dot(wl, n) < 0.0) return clamp(tc * (1.0 - g_of(sum)) / (sum * den), 0.0, 1.0);
        // g(tl) - g(tc) over tc - tl: its limit -g'(tc) = (1 - (1 + tc) e^-tc) / tc^2
        float b = same ? (1.0 - (1.0 + tc) * exp(-tc)) / (tc * tc) : (g_of(tl) - g_of(tc)) / diff;
        return clamp(tc * b / den, 0.0, 1.0);
    }
    float e = max(ein(tc), 1e-30);
    float front = tc * ein(sum) / (sum * e);
    float back = same ? opacity(tc) / e : tc * (e - ein(tl)) / (diff * e);
    float w = 0.5 * (1.0 - dot(wl, v));
    return clamp(w * front + (1.0 - w) * back, 0.0, 1.0);
}
// The map's own share at the mean: exp of half the texel-filtered depth (undone), tile l.
float own_share(Gauss g, vec3 wl, int l) {
    return exp(min(0.5 * centre_tau(g, wl, sm_sigma[l]), 80.0));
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
    vec3 n = g.c2.xyz;                                   // a sheet's normal (scale 0 axis)
    float tc = centre_tau(g, v, 0.0);
    vec3 Ls = vec3(0.0);
    // multiple scattering: a strand's forward and backward albedos, the mean phase (x 4 pi)
    vec3 rho = albedo * g.colour.rgb;
    vec3 af = phase_kind == 3 ? ms_af : rho * (phase_kind == 1 ? 0.5 * (1.0 + phase_g) : 0.5);
    vec3 ab = phase_kind == 3 ? ms_ab : rho - af;
    vec3 pm = phase_kind == 3
              ? texture(hair_albedo, vec2(0.5 * clamp(dot(-v, axis), -1.0, 1.0) + 0.5, 0.5)).rgb
              : vec3(1.0);
    if (phase_kind == 3) { af *= rho; ab *= rho; }
    // a sheet crossed on the way: its depth face-on doubled (the mean over orientations of
    // 1 / |cos|, capped), not this sheet's along the light (edge-on it is a hundred times more)
    float tau_cross = sheet ? 2.0 * centre_tau(g, n, 0.0) : 0.0;
    for (int l = 0; l < n_lights; ++l) {
        vec3 wl;
        float dist;
        vec3 E = light_at(l, mu, wl, dist);
        if (!any(greaterThan(E, vec3(0.0)))) continue;
        float Tn = l < n_shadowed ? noise_T(l, mu) : 1.0;
        float Vs = l < n_shadowed ? surface_V(l, mu) : 1.0;
        float tl = centre_tau(g, wl, 0.0);
        if (l < n_shadowed && tc > 0.0) Tn = min(Tn * own_share(g, wl, l), 1.0);
        float V = Tn * Vs;
        if (V > 0.0 && tc > 0.0) V *= own_factor(sheet, n, tc, tl, v, wl);
        if (multiple && Vs > 0.0) Ls += E * Vs * ms_light(Tn, sheet ? tau_cross : tl, af, ab) * pm / (4.0 * PI);
        Ls += E * V * (phase_kind == 3 ? hair_phase(-v, wl, axis) : vec3(phase_eval(-wl, -v, axis)));
    }
    if (has_env) {
        vec3 k = phase_kind == 1 ? vec3(1.0, phase_g, phase_g * phase_g) : vec3(1.0, 0.0, 0.0);
        vec3 amb = sh_eval(v, k);
        if (phase_kind == 3)               // isotropic environment through the strand's albedo
            amb = sh_eval(v, vec3(1.0, 0.0, 0.0))
                  * texture(hair_albedo, vec2(0.5 * clamp(dot(-v, axis), -1.0, 1.0) + 0.5, 0.5)).rgb;
        if (n_env_own > 0) {               // its own attenuation; the occlusion (env_shadows)
            float w[8], own[8], fac[8];
            for (int k = 0; k < 8; ++k) {
                vec3 wk = env_dir[min(k, 7)];
                // each direction's map holds the Gaussian's own share at its mean: undone, and
                // its own attenuation averaged over it instead, as for the lights above
                own[k] = k < n_env && tc > 0.0 ? own_share(g, wk, n_shadowed + k) : 1.0;
                fac[k] = k < n_env_own && tc > 0.0 ? own_factor(sheet, n, tc, centre_tau(g, wk, 0.0), v, wk) : 1.0;
                float p = phase_kind == 3 ? dot(hair_phase(-v, wk, axis), vec3(0.2126, 0.7152, 0.0722))
                                          : phase_eval(-wk, -v, axis);
                w[k] = k < n_env_own ? p * env_lum[k] : 0.0;
            }
            if (n_env > 0) {
                vec3 ms = vec3(0.0);       // what the occluders scatter on (as for the lights)
                float lum = 0.0;
                for (int k = 0; multiple && k < n_env; ++k) {
                    int l = n_shadowed + k;
                    float Tn = min(noise_T(l, mu) * own[k], 1.0), Vs = surface_V(l, mu);
                    ms += env_lum[k] * Vs * ms_light(Tn, sheet ? tau_cross : centre_tau(g, env_dir[k], 0.0), af, ab);
                    lum += env_lum[k];
                }
                if (lum > 0.0) ms *= sh_eval(v, vec3(1.0, 0.0, 0.0)) * pm / lum;
                amb = amb * env_visible(mu, vec3(0.0), 0.0, w, own, fac) + ms;
            } else {                       // unshadowed: its own attenuation alone
                float num = 0.0, den = 0.0;
                for (int k = 0; k < 8; ++k) { num += w[k] * fac[k]; den += w[k]; }
                amb *= den > 0.0 ? num / den : 1.0;
            }
        }
        Ls += amb;
    }
    GaussOut o;
    o.mean_mass = g.mean_mass; o.c0 = g.c0; o.c1 = g.c1; o.c2 = g.c2;
    o.colour = vec4(g.colour.rgb * (albedo * Ls + emission), g.colour.w);
    lit[i] = o;
}
