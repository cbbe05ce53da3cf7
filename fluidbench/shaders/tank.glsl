// The tank: the domain's twelve edges as lines, or its floor as a checkered quad (u_tile > 0).
#if defined VERTEX_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#pragma input vec4 u_corner             // the line or triangle vertices, domain-local
uniform mat4 u_mvp;
out vec3 v_local;
void main() {
    v_local = texelFetch(u_corner, texel(gl_VertexID), 0).xyz;
    gl_Position = u_mvp * vec4(v_local, 1.0);
}
#elif defined FRAGMENT_SHADER
precision highp float;
in vec3 v_local;
uniform vec3 u_colour;
uniform float u_tile;                   // the floor's checker size; 0 for the edges
uniform vec3 u_axis_a;                  // the floor's two in-plane axes
uniform vec3 u_axis_b;
out vec4 f_colour;
void main() {
    float shade = 1.0;
    if (u_tile > 0.0) {
        ivec2 c = ivec2(floor(vec2(dot(v_local, u_axis_a), dot(v_local, u_axis_b)) / u_tile));
        shade = ((c.x + c.y) & 1) == 0 ? 1.0 : 0.9;
    }
    f_colour = vec4(u_colour * shade, 1.0);
}
#endif
