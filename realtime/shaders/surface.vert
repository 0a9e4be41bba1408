#version 430
// Opaque surfaces (the body under the shell, [[object]]s): world-space triangles seen by the
// pinhole camera of common.glsl (NDC x = (v.r) / (z tan * aspect), y = (v.u) / (z tan)) or, for
// shadow maps, by a light's orthographic frame (light_view).
#include "common.glsl"
in vec3 in_pos;
in vec3 in_nrm;
in vec3 in_rho;
out vec3 v_pos;
out vec3 v_nrm;
out vec3 v_rho;
uniform bool light_view;
uniform vec3 o_r, o_u, o_d;
uniform vec4 o_box;
uniform vec2 o_depth;          // light view: (s_lo, 1 / (s_hi - s_lo))
uniform float z_near, z_far;   // camera view clip range (distances along cam_f)

void main() {
    v_pos = in_pos; v_nrm = in_nrm; v_rho = in_rho;
    if (light_view) {
        vec2 p = (vec2(dot(in_pos, o_r), dot(in_pos, o_u)) - o_box.xy) * o_box.zw * 2.0 - 1.0;
        gl_Position = vec4(p, ((dot(in_pos, o_d) - o_depth.x) * o_depth.y) * 2.0 - 1.0, 1.0);
        return;
    }
    vec3 v = in_pos - cam_o;
    float z = dot(v, cam_f);
    float x = dot(v, cam_r) / (cam_tan * viewport.x / viewport.y), y = dot(v, cam_u) / cam_tan;
    float a = (z_far + z_near) / (z_far - z_near), b = -2.0 * z_far * z_near / (z_far - z_near);
    gl_Position = vec4(x, y, a * z + b, z);
}
