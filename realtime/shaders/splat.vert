#version 430
// One quad per kernel (instance), oriented: the exact silhouettes of the kernel's truncated,
// dilated Gaussians are ellipses on screen (centre c_i, shape E_i, below); the quad is their
// tight bounding box in the frame of the union's principal axes (exactly the ellipse's box for
// one Gaussian, so a thin diagonal blade costs no more fragments than its area needs).
// Kernels crossing the camera plane get the whole viewport (the fragment's ray integral starts
// at t = 0, so nothing is lost at a near plane).
#include "common.glsl"

layout(std430, binding = 1) readonly buffer OrderBuf { uint order[]; };
uniform bool use_order;    // sorted: draw kernels in order[]
uniform bool cover_shape;  // instancing: v_col.w = the coverage shape's squared radius
flat out int v_kernel;
out vec3 v_D;                // un-normalised ray direction at this corner
flat out vec4 v_qo[KG];      // see splat_in.glsl
out vec3 v_qd[KG];
flat out vec4 v_col[KG];
flat out vec4 v_box[KG];     // screen_footprint (common.glsl)

// Silhouette of the ellipsoid {m + A y, |y| <= 1} seen from the camera, in coordinates
// (x/z, y/z): planes through the camera with normal n are tangent iff n^T (S - m m^T) n = 0,
// S = A A^T (a dual conic). With a = mf^2 - Sff > 0 (wholly in front of the camera plane),
// s = (Srf, Suf), q = (mr, mu):  c = (q mf - s) / a,
//   E = [S2 a + Sff q q^T - mf (q s^T + s q^T) + s s^T] / a^2   (expanded: no cancellation
// of the large terms q q^T of a far kernel).
void main() {
    int k = use_order ? int(order[gl_InstanceID]) : gl_InstanceID;
    v_kernel = k;
    vec2 sc = vec2(cam_tan * viewport.x / viewport.y, cam_tan);      // (x/z, y/z) -> NDC
    vec2 cs[KG];
    mat2 Es[KG];
    vec3 wf[KG], wr[KG], wu[KG];           // S'^-1 R^T of f, r sc.x, u sc.y: qd = wf + x wr + y wu
    int n = 0;
    bool full = false;
    float cfp[KG];
    vec2 kk[KG];
    kernel_footprint_get(k, cfp, kk);
    for (int i = 0; i < KG; ++i) {
        Gauss g = gs[k * KG + i];
        vec3 sd = filtered_scale(g, kk[i]), s3 = rc * sd;
        vec3 m = g.mean_mass.xyz - cam_o;
        vec3 Rr = vec3(dot(g.c0.xyz, cam_r), dot(g.c1.xyz, cam_r), dot(g.c2.xyz, cam_r));
        vec3 Ru = vec3(dot(g.c0.xyz, cam_u), dot(g.c1.xyz, cam_u), dot(g.c2.xyz, cam_u));
        vec3 Rf = vec3(dot(g.c0.xyz, cam_f), dot(g.c1.xyz, cam_f), dot(g.c2.xyz, cam_f));
        vec3 ar = Rr * s3, au = Ru * s3, af = Rf * s3;
        wf[i] = Rf / sd;
        wr[i] = Rr / sd * sc.x;
        wu[i] = Ru / sd * sc.y;
        float mf = dot(m, cam_f);
        float Sff = dot(af, af), ext_f = sqrt(Sff);
        bool behind = mf + ext_f <= 0.0;                               // wholly behind the camera
        v_qo[i] = vec4((-m * mat3(g.c0.xyz, g.c1.xyz, g.c2.xyz)) / sd,
                       behind ? 0.0 : g.mean_mass.w * cfp[i]);
        v_col[i] = vec4(g.colour.rgb, cover_shape ? cover_radius2(g) : sd.x * sd.y * sd.z);
        v_box[i] = screen_footprint(g);
        if (behind || full) continue;
        if (mf - ext_f <= 1e-5 * length(m)) { full = true; continue; } // crosses the camera plane
        float a = (mf - ext_f) * (mf + ext_f);
        vec2 q = vec2(dot(m, cam_r), dot(m, cam_u));
        vec2 s = vec2(dot(ar, af), dot(au, af));
        mat2 S2 = mat2(dot(ar, ar), dot(ar, au), dot(ar, au), dot(au, au));
        mat2 E = (S2 * a + Sff * outerProduct(q, q) - mf * (outerProduct(q, s) + outerProduct(s, q))
                  + outerProduct(s, s)) / (a * a);
        vec2 c = (q * mf - s) / a;
        cs[n] = c / sc;
        Es[n] = mat2(E[0][0] / (sc.x * sc.x), E[0][1] / (sc.x * sc.y),
                     E[1][0] / (sc.x * sc.y), E[1][1] / (sc.y * sc.y));
        ++n;
    }
    vec2 corner;
    if (full) {
        corner = vec2((gl_VertexID & 1) == 0 ? -1.0 : 1.0, (gl_VertexID & 2) == 0 ? -1.0 : 1.0);
    } else if (n == 0) {
        gl_Position = vec4(-2.0, -2.0, 0.0, 1.0);                      // nothing: no area
        return;
    } else {
        // principal axes of the union: sum of shapes + spread of the centres
        vec2 cm = vec2(0.0);
        for (int i = 0; i < n; ++i) cm += cs[i];
        cm /= float(n);
        mat2 M = mat2(0.0);
        for (int i = 0; i < n; ++i) M += Es[i] + outerProduct(cs[i] - cm, cs[i] - cm);
        float th = 0.5 * atan(2.0 * M[0][1], M[0][0] - M[1][1]);      // atan2: safe at M01 = 0
        vec2 e1 = vec2(cos(th), sin(th)), e2 = vec2(-e1.y, e1.x);
        vec2 lo = vec2(3.4e38), hi = vec2(-3.4e38);
        for (int i = 0; i < n; ++i) {
            vec2 p = vec2(dot(cs[i], e1), dot(cs[i], e2));
            vec2 h = sqrt(max(vec2(dot(e1, Es[i] * e1), dot(e2, Es[i] * e2)), 0.0));
            lo = min(lo, p - h);
            hi = max(hi, p + h);
        }
        float margin = 1.0 * max(2.0 / viewport.x, 2.0 / viewport.y);  // float32 slack
        lo -= margin;
        hi += margin;
        vec2 b = vec2((gl_VertexID & 1) == 0 ? lo.x : hi.x, (gl_VertexID & 2) == 0 ? lo.y : hi.y);
        corner = b.x * e1 + b.y * e2;
        if (any(isnan(corner)) || any(isinf(corner))) corner = vec2(-2.0);
    }
    gl_Position = vec4(corner, 0.0, 1.0);
    v_D = cam_f + corner.x * sc.x * cam_r + corner.y * sc.y * cam_u;
    for (int i = 0; i < KG; ++i) v_qd[i] = wf[i] + corner.x * wr[i] + corner.y * wu[i];
}
