#version 310 es
// Scalar field (report section 2.3): one invocation per node-centred sample (S^3 in all), each
// doing the scene's neighbourhood query over the sorted particles and accumulating the colour
// field phi(x) = sum_j (m / rho_j) W_poly6(|x - x_j|, h) and its gradient in the same pass.
#if defined VERTEX_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#include "grid_inc.glsl"
uniform highp sampler2D u_position;
uniform highp sampler2D u_density;
uniform highp isampler2D u_cell_start;
uniform int u_samples;
uniform vec3 u_spacing;
#include "query_inc.glsl"
out vec4 v_field;
void main() {
    int s = u_samples;
    ivec3 node = ivec3(gl_VertexID % s, (gl_VertexID / s) % s, gl_VertexID / (s * s));
    vec3 x = vec3(node) * u_spacing;
    ivec3 lo;
    ivec3 hi;
    query_range(x, lo, hi);
    float phi = 0.0;
    vec3 grad = vec3(0.0);
    for (int z = lo.z; z <= hi.z; ++z) {
        for (int y = lo.y; y <= hi.y; ++y) {
            int next_x;
            for (int xc = lo.x; xc <= hi.x; xc = next_x) {
                int begin;
                int end;
                row_span(xc, hi.x, y, z, begin, end, next_x);
                for (int j = begin; j < end; ++j) {
                    vec3 d = x - texelFetch(u_position, texel(j), 0).xyz;
                    float q2 = dot(d, d) * (1.0 / (H * H));
                    if (q2 < 1.0) {
                        float volume = 1.0 / texelFetch(u_density, texel(j), 0).x;
                        float w = 1.0 - q2;
                        phi += volume * w * w * w;
                        grad += (volume * w * w) * d;
                    }
                }
            }
        }
    }
    // the constants are applied once, outside the loop: fewer roundings, same as the reference
    v_field = vec4(MASS * POLY6_COEF * phi, (-6.0 * MASS * POLY6_COEF / (H * H)) * grad);
}
#endif
