#version 430
// Supersampling's box filter: each output pixel is the mean of its factor x factor sub-pixels
// (the supersampled image is exactly factor times the output's size, so blocks align).
layout(binding = 0) uniform sampler2D src;
uniform int factor;
out vec4 colour;

void main() {
    ivec2 p = ivec2(gl_FragCoord.xy) * factor;
    vec4 s = vec4(0.0);
    for (int y = 0; y < factor; ++y)
        for (int x = 0; x < factor; ++x) s += texelFetch(src, p + ivec2(x, y), 0);
    colour = s / float(factor * factor);
}
