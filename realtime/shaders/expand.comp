#version 430
// Impulses -> world Gaussians (impulses.py step 3, to_gaussians): Gaussian g of impulse m has
// mean p + F m_g, covariance (F R_g S_g)(F R_g S_g)^T, mass a_g |w| |det F|, colour c_g tint.
// The frame is made orthonormal here by a one-sided Jacobi SVD of A = F R_g S_g (Hestenes):
// column rotations orthogonalise A's columns, whose norms are the scales; a sheet's zero
// column is never rotated (its dot products are exactly 0), so sheets stay exactly flat.
#include "common.glsl"
layout(local_size_x = 64) in;

struct Imp { vec4 pos_w; vec4 c0; vec4 c1; vec4 c2; vec4 tint; uvec4 id; };
layout(std430, binding = 4) readonly buffer ImpBuf { Imp imps[]; };
layout(std430, binding = 7) writeonly buffer OutBuf { Gauss outg[]; };

uniform int n_items;                 // impulses x group
uniform int groups_x;
uniform vec3 k_offset[KG];
uniform mat3 k_axes[KG];           // R_g diag(s_g)
uniform float k_mass[KG];
uniform vec3 k_colour[KG];

void main() {
    int gid = int(gl_GlobalInvocationID.x + gl_GlobalInvocationID.y * uint(groups_x) * 64u);
    if (gid >= n_items) return;
    int m = gid / group, g = gid - m * group;
    Imp im = imps[m];
    mat3 F = mat3(im.c0.xyz * im.c0.w, im.c1.xyz * im.c1.w, im.c2.xyz * im.c2.w);
    mat3 A = F * k_axes[g];
    vec3 b[3] = vec3[3](A[0], A[1], A[2]);
    for (int sweep = 0; sweep < 6; ++sweep) {
        for (int pq = 0; pq < 3; ++pq) {
            int p = pq == 2 ? 1 : 0, q = pq == 0 ? 1 : 2;
            float al = dot(b[p], b[p]), be = dot(b[q], b[q]), ga = dot(b[p], b[q]);
            if (abs(ga) <= 1e-9 * sqrt(al * be)) continue;
            float zeta = (be - al) / (2.0 * ga);
            float t = (zeta >= 0.0 ? 1.0 : -1.0) / (abs(zeta) + sqrt(1.0 + zeta * zeta));
            float c = inversesqrt(1.0 + t * t), s = c * t;
            vec3 bp = c * b[p] - s * b[q];
            b[q] = s * b[p] + c * b[q];
            b[p] = bp;
        }
    }
    vec3 sc = vec3(length(b[0]), length(b[1]), length(b[2]));
    vec3 U[3];
    for (int i = 0; i < 3; ++i) U[i] = sc[i] > 0.0 ? b[i] / sc[i] : vec3(0.0);
    for (int i = 0; i < 3; ++i)              // a zero scale (sheet): the normal of the others
        if (!(sc[i] > 0.0)) U[i] = normalize(cross(U[(i + 1) % 3], U[(i + 2) % 3]));
    float detF = abs(im.c0.w * im.c1.w * im.c2.w);
    outg[gid].mean_mass = vec4(im.pos_w.xyz + F * k_offset[g], k_mass[g] * abs(im.pos_w.w) * detF);
    outg[gid].c0 = vec4(U[0], sc.x);
    outg[gid].c1 = vec4(U[1], sc.y);
    outg[gid].c2 = vec4(U[2], sc.z);
    outg[gid].colour = vec4(k_colour[g] * im.tint.rgb, sc.x * sc.y * sc.z == 0.0 ? 1.0 : 0.0);
}
