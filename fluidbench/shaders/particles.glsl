// The particles as round points over the surface (optional in a rendered frame).
#if defined VERTEX_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#pragma input vec4 u_position
uniform mat4 u_mvp;
uniform float u_point_size;
void main() {
    gl_Position = u_mvp * vec4(texelFetch(u_position, texel(gl_VertexID), 0).xyz, 1.0);
    // perspective size: a particle looks as large as its spacing
    gl_PointSize = max(1.0, u_point_size / gl_Position.w);
}
#elif defined FRAGMENT_SHADER
precision highp float;
uniform vec3 u_colour;
out vec4 f_colour;
void main() {
    vec2 d = 2.0 * gl_PointCoord - 1.0;
    float r2 = dot(d, d);
    if (r2 > 1.0) {
        discard;
    }
    f_colour = vec4(u_colour * (0.55 + 0.45 * sqrt(1.0 - r2)), 1.0);
}
#endif
