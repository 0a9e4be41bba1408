#version 430
// MSAA resolve: each pixel the mean of its samples (the sub-pixel coverage masks' box filter).
layout(binding = 0) uniform sampler2DMS src;
uniform int samples;
out vec4 colour;

void main() {
    vec4 s = vec4(0.0);
    for (int i = 0; i < samples; ++i) s += texelFetch(src, ivec2(gl_FragCoord.xy), i);
    colour = s / float(samples);
}
