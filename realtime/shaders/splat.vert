#version 430
// One screen-aligned quad per kernel (instance): the exact screen bounding box of its
// Gaussians' truncated, dilated ellipsoids; kernels crossing the camera plane get the whole
// viewport (the fragment's ray integral starts at t = 0, so nothing is lost at a near plane).
#include "common.glsl"

layout(std430, binding = 1) readonly buffer OrderBuf { uint order[]; };
uniform bool use_order;    // sorted: draw kernels in order[]
flat out int v_kernel;


void main() {
    int k = use_order ? int(order[gl_InstanceID]) : gl_InstanceID;
    v_kernel = k;
    float aspect = viewport.x / viewport.y;
    vec2 lo = vec2(1e30), hi = vec2(-1e30);
    bool full = false, any = false;
    for (int i = 0; i < group; ++i) {
        Gauss g = gs[k * group + i];
        vec3 s = rc * dilated_scale(g);
        vec3 m = g.mean_mass.xyz - cam_o;
        // camera-space components of the ellipsoid's axes A = R diag(rc s)
        vec3 ar = vec3(dot(g.c0.xyz, cam_r), dot(g.c1.xyz, cam_r), dot(g.c2.xyz, cam_r)) * s;
        vec3 au = vec3(dot(g.c0.xyz, cam_u), dot(g.c1.xyz, cam_u), dot(g.c2.xyz, cam_u)) * s;
        vec3 af = vec3(dot(g.c0.xyz, cam_f), dot(g.c1.xyz, cam_f), dot(g.c2.xyz, cam_f)) * s;
        float mr = dot(m, cam_r), mu = dot(m, cam_u), mf = dot(m, cam_f);
        float Sff = dot(af, af);
        float ext_f = sqrt(Sff);
        if (mf + ext_f <= 0.0) continue;                       // wholly behind the camera
        any = true;
        if (mf - ext_f <= 1e-5 * length(m)) { full = true; break; }   // crosses the camera plane
        float a = (mf - ext_f) * (mf + ext_f);
        // x: l^2 a - 2 l b + c = 0, b = mr mf - Srf, c = mr^2 - Srr; disc = b^2 - a c expanded
        float Srr = dot(ar, ar), Srf = dot(ar, af), Suu = dot(au, au), Suf = dot(au, af);
        float bx = mr * mf - Srf, by = mu * mf - Suf;
        float dx = mf * mf * Srr - 2.0 * mr * mf * Srf + mr * mr * Sff + Srf * Srf - Sff * Srr;
        float dy = mf * mf * Suu - 2.0 * mu * mf * Suf + mu * mu * Sff + Suf * Suf - Sff * Suu;
        vec2 sq = sqrt(max(vec2(dx, dy), 0.0));
        vec2 b = vec2(bx, by);
        vec2 l0 = (b - sq) / a, l1 = (b + sq) / a;              // ranges of x/z and y/z
        vec2 sc = vec2(cam_tan * aspect, cam_tan);
        lo = min(lo, l0 / sc);
        hi = max(hi, l1 / sc);
    }
    if (full) { lo = vec2(-1.0); hi = vec2(1.0); }
    vec2 px = 2.0 / viewport;                                  // one pixel of margin
    lo = max(lo - px, vec2(-1.0));
    hi = min(hi + px, vec2(1.0));
    if (!any || lo.x >= hi.x || lo.y >= hi.y) {                // nothing on screen: no area
        gl_Position = vec4(-2.0, -2.0, 0.0, 1.0);
        return;
    }
    vec2 c = vec2((gl_VertexID & 1) == 0 ? lo.x : hi.x, (gl_VertexID & 2) == 0 ? lo.y : hi.y);
    gl_Position = vec4(c, 0.0, 1.0);
}
