#version 430
#define FRAGMENT
// Back-to-front EWA splatting: kernels drawn far to near, premultiplied "over" blending
//   rgb: L = C + (1 - alpha) L      a: T = (1 - alpha) T   (cleared to (L_bg, 1)).
// Exact for kernels that do not overlap along a ray. No discard: the samples query counts
// exactly the fragments shaded (a miss blends (0, 0), which changes nothing).
#include "common.glsl"
#include "splat_in.glsl"

out vec4 colour;

void main() {
    KEval e = kernel_here();
    colour = e.tau > 0.0 ? vec4(e.C, e.alpha) : vec4(0.0);
}
