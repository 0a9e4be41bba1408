#version 430
// Renderer.count_work: the fragments a splat draw rasterizes, counted by an occlusion query
// (colour writes masked, no depth buffer, no discard: every rasterized fragment counts).
void main() {}
