#version 430
#define FRAGMENT
// Back-to-front EWA splatting: kernels drawn far to near, premultiplied "over" blending
//   rgb: L = C + (1 - alpha) L      a: T = (1 - alpha) T   (cleared to (L_bg, 1)).
// Exact for kernels that do not overlap along a ray. No discard: the samples query counts
// exactly the fragments shaded (a miss blends (0, 0), which changes nothing).
// With msaa = 4 (sub-pixel coverage masks, splat_in.glsl coverage_mask) the kernel covers only
// the samples where its footprint lies, at a proportionally higher opacity.
#include "common.glsl"
#include "splat_in.glsl"

out vec4 colour;
uniform int msaa;

void main() {
    KEval e = kernel_here();
    colour = e.tau > 0.0 ? vec4(e.C, e.alpha) : vec4(0.0);
    if (msaa > 0 && e.tau > 0.0) {
        float a = e.alpha;
        gl_SampleMask[0] = coverage_mask(a) & gl_SampleMaskIn[0];
        colour *= a / max(e.alpha, 1e-30);
    }
}
