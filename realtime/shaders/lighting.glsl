// Realtime lighting (realtime/lighting.py): the scene's lights, the environment as order-2
// spherical harmonics, the material's phase function and the opacity shadow maps. Included by
// the per-Gaussian shading pass (shade.comp) and the surface pass (surface.frag).
//
// Lights: type 0 directional (light_a.xyz = unit direction the light travels, rgb = irradiance),
// 1 point (light_a.xyz = position, rgb = intensity), 2 spot (as point; light_b = axis, cos of
// the cutoff and of the beam width: Mitsuba's linear falloff in angle), 3 area (a point light
// at the shape's centroid: rgb = radiance * area, light_b.xyz = its normal: cosine falloff).

#ifndef MAX_LIGHTS
#define MAX_LIGHTS 4
#endif
#ifndef MAX_SHADOWED
#define MAX_SHADOWED 10       // shadow map tiles: the first 2 lights, then up to 8 environment directions
#endif
#ifndef OSM_TEX
#define OSM_TEX 4             // RGBA32F atlases of the opacity maps: 4 layers each
#endif

uniform int n_lights;
uniform int light_type[MAX_LIGHTS];
uniform vec3 light_rgb[MAX_LIGHTS];
uniform vec4 light_a[MAX_LIGHTS];
uniform vec4 light_b[MAX_LIGHTS];
uniform vec3 sh_env[9];          // environment radiance, real SH l <= 2 (rgb per coefficient)
uniform bool has_env;

// Shadow maps are tiles of atlases (tile l at x in [l, l + 1) / n_tiles): tile l's frame is
// ortho along sm_d (the direction light travels), axes sm_r, sm_u; sm_box = (u0, v0,
// 1/(u1-u0), 1/(v1-v0)); sm_depth = (s_start, layer thickness, layers, bias). Tiles 0 ..
// n_shadowed - 1 belong to the first lights, the next n_env to environment directions.
uniform int n_shadowed;
uniform int n_tiles;
uniform vec3 sm_r[MAX_SHADOWED];
uniform vec3 sm_u[MAX_SHADOWED];
uniform vec3 sm_d[MAX_SHADOWED];
uniform vec4 sm_box[MAX_SHADOWED];
uniform vec4 sm_depth[MAX_SHADOWED];
uniform vec2 sm_surf[MAX_SHADOWED];   // surface depth map: (s_lo, 1 / (s_hi - s_lo))
uniform float sm_sigma[MAX_SHADOWED]; // the noise map's texel filter (world std dev)
layout(binding = 3) uniform sampler2D osm_atlas[OSM_TEX];
layout(binding = 7) uniform sampler2D surf_atlas;
layout(binding = 8) uniform sampler2D first_atlas;   // deep maps: first-hit light depth
uniform bool sm_deep;
// Environment occlusion: n_env directions towards the environment (env_dir) with the
// environment's radiance luminance from there (env_lum); the SH term is scaled by the
// weighted fraction of them that the noise and the surfaces leave visible.
uniform int n_env;
uniform int n_env_own;        // env_dir's directions (n_env shadowed, or unshadowed ones: a
                              // Gaussian's own attenuation is averaged over them)
uniform vec3 env_dir[8];
uniform float env_lum[8];
uniform float env_cone_tan;   // tan of the half-angle of the cone each direction stands for

// Phase (propagation convention as the Mitsuba reference: light travels along d_in, leaves
// along w_out): 0 isotropic, 1 Henyey-Greenstein (g), 2 fibre (lobe width beta about axis t).
uniform int phase_kind;
uniform float phase_g;
uniform float phase_beta;

float phase_eval(vec3 d_in, vec3 w_out, vec3 t) {
    if (phase_kind == 1) {
        float g = phase_g, den = 1.0 + g * g - 2.0 * g * dot(d_in, w_out);
        return (1.0 - g * g) / (4.0 * PI * den * sqrt(den));
    }
    if (phase_kind == 2) {                       // x = w.t ~ N(d.t, beta) on [-1, 1], uniform azimuth
        float mu = dot(d_in, t), s = phase_beta * sqrt(2.0);
        float z = 0.5 * (erf_s((1.0 - mu) / s) - erf_s((-1.0 - mu) / s));
        float x = (dot(w_out, t) - mu) / s;
        return exp(-x * x) / (phase_beta * sqrt(2.0 * PI) * max(z, 1e-12)) / (2.0 * PI);
    }
    return 1.0 / (4.0 * PI);
}

// Real SH basis, l <= 2 (the usual order: Y00, Y1-1, Y10, Y11, Y2-2, Y2-1, Y20, Y21, Y22).
void sh_basis(vec3 n, out float y[9]) {
    y[0] = 0.282095;
    y[1] = 0.488603 * n.y; y[2] = 0.488603 * n.z; y[3] = 0.488603 * n.x;
    y[4] = 1.092548 * n.x * n.y; y[5] = 1.092548 * n.y * n.z;
    y[6] = 0.315392 * (3.0 * n.z * n.z - 1.0);
    y[7] = 1.092548 * n.x * n.z; y[8] = 0.546274 * (n.x * n.x - n.y * n.y);
}
// sum_lm k_l c_lm Y_lm(n): k = (1, 1, 1) radiance; (pi, 2pi/3, pi/4) cosine irradiance
// (Ramamoorthi-Hanrahan 2001); (1, g, g^2) a Henyey-Greenstein phase (Funk-Hecke).
vec3 sh_eval(vec3 n, vec3 k) {
    float y[9];
    sh_basis(n, y);
    vec3 r = sh_env[0] * y[0] * k.x;
    for (int i = 1; i < 4; ++i) r += sh_env[i] * y[i] * k.y;
    for (int i = 4; i < 9; ++i) r += sh_env[i] * y[i] * k.z;
    return max(r, vec3(0.0));
}

// Incident light l at x: direction towards the light (wl), distance and unshadowed radiance
// scale (irradiance on a plane facing it); 0 outside a spot's cone or behind an area light.
vec3 light_at(int l, vec3 x, out vec3 wl, out float dist) {
    int ty = light_type[l];
    if (ty == 0) { wl = -light_a[l].xyz; dist = 3.4e38; return light_rgb[l]; }
    vec3 v = light_a[l].xyz - x;
    dist = max(length(v), 1e-12);
    wl = v / dist;
    float f = 1.0 / (dist * dist);
    if (ty == 2) {
        float c = dot(-wl, light_b[l].xyz);
        float ang = acos(clamp(c, -1.0, 1.0)), cut = acos(light_b[l].w), beam = acos(light_a[l].w);
        f *= ang <= beam ? 1.0 : (ang >= cut ? 0.0 : (cut - ang) / max(cut - beam, 1e-6));
    } else if (ty == 3) {
        f *= max(dot(-wl, light_b[l].xyz), 0.0);
    }
    return light_rgb[l] * f;
}

// Transmittance of the noise from x towards shadowed light l (opacity shadow map: optical
// depth at layer boundaries s_start + (j+1) dz, linear in between, bilinear across texels).
vec2 tile_uv(int l, vec2 uv) {       // inside the tile, half a texel from its borders
    vec2 h = 0.5 / vec2(textureSize(first_atlas, 0)) * vec2(float(n_tiles), 1.0);
    uv = clamp(uv, h, 1.0 - h);
    return vec2((float(l) + uv.x) / float(n_tiles), uv.y);
}
float osm_layer(int j, vec2 uv) {
    // sampler arrays may only be indexed by constants or dynamically uniform values: select
    // the atlas in a loop of constant bounds; explicit LOD, since the branch is not uniform
    int t = j / 4, c = j - 4 * t;
    float r = 0.0;
    for (int i = 0; i < OSM_TEX; ++i) {
        if (i == t) r = textureLod(osm_atlas[i], uv, 0.0)[c];
    }
    return r;
}
vec2 sm_uv(int l, vec3 x) {
    return (vec2(dot(x, sm_r[l]), dot(x, sm_u[l])) - sm_box[l].xy) * sm_box[l].zw;
}
float osm_layer_at(int j, ivec2 q) {      // osm_layer at one texel
    int t = j / 4, c = j - 4 * t;
    float r = 0.0;
    for (int i = 0; i < OSM_TEX; ++i) {
        if (i == t) r = texelFetch(osm_atlas[i], q, 0)[c];
    }
    return r;
}
// The surfaces' light depth at atlas texel q of tile l (3.4e38: none).
float surf_depth_at(int l, ivec2 q) {
    float m = texelFetch(surf_atlas, q, 0).r;
    return m < 1.0 ? sm_surf[l].x + m / sm_surf[l].y : 3.4e38;
}
// Transmittance of the noise from x towards shadowed light l: the optical depth at the layer
// boundaries of the 4 texels around x (linear between boundaries, bilinear across texels), x
// moved into each texel as the noise was (osm.frag transport): by the difference of the
// surfaces' light depth there and under x, so that x keeps its height over a slanted surface.
// (A thin layer on a surface seen by a texel wider than the layer is thick: without it, fur at
// the far side of a texel counted all the fur rooted at its near side as above it, and the fur
// bunny's fur under the sun saw a sixth of the reference's light.)
float noise_T(int l, vec3 x) {
    vec2 uv = sm_uv(l, x);
    if (any(lessThan(uv, vec2(0.0))) || any(greaterThan(uv, vec2(1.0)))) return 1.0;
    int nl = int(sm_depth[l].z);
    ivec2 size = textureSize(first_atlas, 0);
    int side = size.y;                                           // texels per tile side
    vec2 p = vec2(float(l * side) + uv.x * float(side), uv.y * float(side)) - 0.5;
    ivec2 i0 = ivec2(floor(p));
    vec2 w = p - vec2(i0);
    float sx = dot(x, sm_d[l]);
    float ax = textureLod(surf_atlas, tile_uv(l, uv), 0.0).r;    // the surface under x
    ax = ax < 1.0 ? sm_surf[l].x + ax / sm_surf[l].y : 3.4e38;
    float texel = 1.0 / (sm_box[l].z * float(side));             // world width of a texel
    float T = 0.0;
    for (int c = 0; c < 4; ++c) {
        ivec2 q = clamp(i0 + ivec2(c & 1, c >> 1), ivec2(l * side, 0), ivec2(l * side + side - 1, side - 1));
        float wq = ((c & 1) == 1 ? w.x : 1.0 - w.x) * ((c >> 1) == 1 ? w.y : 1.0 - w.y);
        float s0 = sm_deep ? texelFetch(first_atlas, q, 0).r : sm_depth[l].x;
        if (s0 > 1e37) { T += wq; continue; }                    // no noise in this texel
        float bq = surf_depth_at(l, q), ds = bq - ax;
        float s = sx + (ax < 1e37 && bq < 1e37 && abs(ds) <= 20.0 * texel ? ds : 0.0);
        float f = (s - s0) / sm_depth[l].y - 1.0;                // layer-boundary index
        if (f < -1.0) { T += wq; continue; }
        int j = int(floor(f));
        float t0 = j < 0 ? 0.0 : osm_layer_at(min(j, nl - 1), q);
        float t1 = osm_layer_at(clamp(j + 1, 0, nl - 1), q);
        T += wq * exp(-max(mix(t0, t1, clamp(f - float(j), 0.0, 1.0)), 0.0));
    }
    return T;
}
// Opaque surfaces between x and the light of tile l (depth map, 2x2 percentage-closer filter).
float surface_V(int l, vec3 x) {
    vec2 uv = sm_uv(l, x);
    if (any(lessThan(uv, vec2(0.0))) || any(greaterThan(uv, vec2(1.0)))) return 1.0;
    float s = (dot(x, sm_d[l]) - sm_surf[l].x) * sm_surf[l].y;
    vec2 ts = vec2(float(n_tiles), 1.0) / vec2(textureSize(surf_atlas, 0));
    float v = 0.0;
    for (int i = 0; i < 4; ++i) {
        vec2 o = (vec2(i & 1, i >> 1) - 0.5) * ts;
        float m = textureLod(surf_atlas, tile_uv(l, uv + o), 0.0).r;  // 1: no surface here
        v += m >= 1.0 || s <= m + sm_depth[l].w ? 0.25 : 0.0;
    }
    return v;
}
float shadow(int l, vec3 x) {
    return l < n_shadowed ? noise_T(l, x) * surface_V(l, x) : 1.0;
}
// The fraction of the environment's light, weighted by w(direction) (a phase or a cosine, times
// the radiance's luminance there), that reaches x past the noise and the surfaces.
// A receiving surface (normal n != 0) looks up from above itself by ``offset`` scaled with the
// slope towards the light (normal-offset shadows: no acne at grazing light).
vec3 lookup_point(vec3 x, vec3 n, float offset, vec3 wl) {
    return x + n * offset * min(1.0 / max(abs(dot(n, wl)), 0.1), 10.0);
}
// ``own[k]``: the factor that takes the receiver's own share out of direction k's map (half its
// texel-filtered optical depth at its mean), ``fac[k]``: its own attenuation instead (averaged
// over where it scatters; shade.comp own_factor).
float env_visible(vec3 x, vec3 n, float offset, float w[8], float own[8], float fac[8]) {
    float num = 0.0, den = 0.0;
    for (int k = 0; k < n_env; ++k) {
        int l = n_shadowed + k;
        vec3 y = lookup_point(x, n, offset, env_dir[k]);
        num += w[k] * min(noise_T(l, y) * own[k], 1.0) * fac[k] * surface_V(l, y);
        den += w[k];
    }
    return den > 0.0 ? num / den : 1.0;
}

// The same fraction for a receiving surface, each direction standing for its cone of the sphere
// (solid angle 4 pi / n_env, half-angle atan(env_cone_tan)): a point lookup would give each
// direction a hard shadow (long sharp streaks from the low ones). Percentage-closer soft shadows
// (Fernando 2005) with the cone as the light: the mean depth of the blockers found in a disk,
// then visibility averaged over the penumbra that cone casts from that depth, 8 taps each on a
// Vogel spiral rotated per pixel.
// A tap at offset o (across tile l's light frame) from y: where the ray from y tilted within the
// cone passes at lateral offset o (orthographic map: y + o, the depth of y), unless the
// receiver's own plane through y (normal n) is in front there: then the tap slides along the
// light onto that plane, so the receiver never shadows itself (a cone around a low direction
// dips below the horizon, which the cosine weight of the direction already accounts for).
vec3 cone_tap(vec3 y, vec3 n, int l, vec3 o) {
    float c = dot(sm_d[l], n);
    vec3 q = y + o - sm_d[l] * (dot(o, n) / (abs(c) > 0.1 ? c : (c < 0.0 ? -0.1 : 0.1)));
    return dot(q - y, sm_d[l]) < 0.0 ? q : y + o;
}
float env_visible_soft(vec3 x, vec3 n, float offset, float w[8], float jitter) {
    const int TAPS = 8;
    float num = 0.0, den = 0.0;
    for (int k = 0; k < n_env; ++k) {
        int l = n_shadowed + k;
        vec3 y = lookup_point(x, n, offset, env_dir[k]);
        float sy = dot(y, sm_d[l]);
        float range = 1.0 / sm_surf[l].y;
        float tile = 1.0 / max(sm_box[l].z, sm_box[l].w);       // the tile's width in world units
        // blockers: surfaces (depth map) and the noise's first hit (deep map) before y
        float search = env_cone_tan * (sy - sm_surf[l].x);
        search = min(search, tile);
        float near_b = -3.0e38, n_b = 0.0;   // the nearest blocker: contact shadows stay tight
        for (int i = 0; i < TAPS; ++i) {
            float a = 2.39996323 * (float(i) + jitter), r = sqrt((float(i) + 0.5) / float(TAPS));
            vec3 q = cone_tap(y, n, l, search * r * (cos(a) * sm_r[l] + sin(a) * sm_u[l]));
            vec2 uv = sm_uv(l, q);
            if (any(lessThan(uv, vec2(0.0))) || any(greaterThan(uv, vec2(1.0)))) continue;
            vec2 t = tile_uv(l, uv);
            float m = textureLod(surf_atlas, t, 0.0).r;
            float bm = m < 1.0 ? sm_surf[l].x + m * range : 3.0e38;
            float b = min(bm, sm_deep ? textureLod(first_atlas, t, 0.0).r : 3.0e38);
            if (b < dot(q, sm_d[l]) - sm_depth[l].w * range) { near_b = max(near_b, b); n_b += 1.0; }
        }
        float v = 1.0;
        if (n_b > 0.0) {
            float pen = min(env_cone_tan * (sy - near_b), tile);
            v = 0.0;
            for (int i = 0; i < TAPS; ++i) {
                float a = 2.39996323 * (float(i) + jitter), r = sqrt((float(i) + 0.5) / float(TAPS));
                vec3 q = cone_tap(y, n, l, pen * r * (cos(a) * sm_r[l] + sin(a) * sm_u[l]));
                v += noise_T(l, q + (x - y)) * surface_V(l, q);   // the noise's at the surface
            }
            v /= float(TAPS);
        }
        num += w[k] * v;
        den += w[k];
    }
    return den > 0.0 ? num / den : 1.0;
}
