// The particles as round points over the surface, in one colour or coloured by a quantity.
// defines: COLOUR_MAP_SIZE=256
#if defined VERTEX_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#pragma input vec4 u_position
#pragma input vec4 u_velocity
#pragma input vec2 u_density            // rho, pressure
#pragma input vec4 u_colour_map         // COLOUR_MAP_SIZE colours from low to high
uniform mat4 u_mvp;
uniform float u_point_size;
uniform int u_colour_by;                // 0: u_colour; 1 speed, 2 density, 3 pressure
uniform vec2 u_range;                   // the quantity at the map's two ends
uniform vec3 u_colour;
out vec3 v_colour;
void main() {
    gl_Position = u_mvp * vec4(texelFetch(u_position, texel(gl_VertexID), 0).xyz, 1.0);
    // perspective size: a particle looks as large as its spacing
    gl_PointSize = max(1.0, u_point_size / gl_Position.w);
    v_colour = u_colour;
    if (u_colour_by != 0) {
        vec2 rho_p = texelFetch(u_density, texel(gl_VertexID), 0).xy;
        float value = u_colour_by == 1
            ? length(texelFetch(u_velocity, texel(gl_VertexID), 0).xyz)
            : (u_colour_by == 2 ? rho_p.x : rho_p.y);
        float t = clamp((value - u_range.x) / (u_range.y - u_range.x), 0.0, 1.0);
        v_colour = texelFetch(u_colour_map, texel(int(round(t * float(COLOUR_MAP_SIZE - 1)))),
                              0).rgb;
    }
}
#elif defined FRAGMENT_SHADER
precision highp float;
in vec3 v_colour;
out vec4 f_colour;
void main() {
    vec2 d = 2.0 * gl_PointCoord - 1.0;
    float r2 = dot(d, d);
    if (r2 > 1.0) {
        discard;
    }
    f_colour = vec4(v_colour * (0.55 + 0.45 * sqrt(1.0 - r2)), 1.0);
}
#endif
