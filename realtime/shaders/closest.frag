#version 430
#define FRAGMENT
// Depth-tested pass: the closest kernel per pixel (depth = its tau-weighted depth along the
// ray, log-mapped). instancing (shape_r > 0): the kernel's opaque shape is the union of its
// Gaussians' ellipsoids of Mahalanobis radius shape_r, each pixel with the colour of the
// Gaussian the ray passes closest to, depth-tested at its depth (paper Fig. 4 left). hybrid (shape_r = 0):
// every fragment whose opacity exceeds alpha_cut competes; the closest kernel's index is kept.
#include "common.glsl"
#include "splat_in.glsl"

layout(location = 0) out vec4 colour;
layout(location = 1) out int kernel_id;
uniform float alpha_cut;
uniform float shape_r;      // instancing's radius in sigmas; < 0: each Gaussian's coverage shape
uniform bool cover_shape;

void main() {
    vec3 d = here_dir();
    if (shape_r != 0.0) {                 // instancing
        KEval e = kernel_shape_here(cover_shape);
        if (!(e.e2 < (cover_shape ? 1.0 : shape_r * shape_r))) discard;
        colour = vec4(e.ce, 1.0);
        gl_FragDepth = log_depth(e.te);
    } else {                              // hybrid's closest kernel
        KEval e = kernel_here();
        if (!(e.alpha > alpha_cut) || !(e.tau > 0.0)) discard;
        colour = vec4(e.C / e.alpha, 1.0);
        gl_FragDepth = log_depth(e.t);
    }
    kernel_id = v_kernel + 1;             // 0: no kernel (the cleared value)
}
