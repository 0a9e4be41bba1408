#version 430
#define FRAGMENT
// Depth-tested pass: the closest kernel per pixel (depth = its tau-weighted depth along the
// ray, log-mapped). instancing: draw it opaque with its colour (paper Fig. 4 left);
// hybrid: store its index for Eq. 13. Fragments whose opacity is below alpha_cut are not
// part of the kernel's opaque shape: discarded.
#include "common.glsl"

flat in int v_kernel;
layout(location = 0) out vec4 colour;
layout(location = 1) out int kernel_id;
uniform float alpha_cut;

void main() {
    vec3 d = frag_ray();
    KEval e = kernel_eval(v_kernel, cam_o, d);
    if (!(e.alpha > alpha_cut)) discard;
    colour = vec4(e.C / e.alpha, 1.0);
    kernel_id = v_kernel + 1;           // 0: no kernel (the cleared value)
    gl_FragDepth = log_depth(e.t);
}
