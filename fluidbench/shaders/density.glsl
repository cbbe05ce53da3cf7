#version 310 es
// Stage 5 (report section 2.2, first pass): SPH density rho_i = sum_j m W_poly6(|x_i - x_j|)
// over the query's cells, i itself included, then the Tait pressure (clamped at zero).
#if defined VERTEX_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#include "grid_inc.glsl"
uniform highp sampler2D u_position;
uniform highp isampler2D u_cell_start;
#include "query_inc.glsl"
out vec2 v_density_pressure;
void main() {
    vec3 p = texelFetch(u_position, texel(gl_VertexID), 0).xyz;
    ivec3 lo;
    ivec3 hi;
    query_range(p, lo, hi);
    float sum = 0.0;
    for (int z = lo.z; z <= hi.z; ++z) {
        for (int y = lo.y; y <= hi.y; ++y) {
            int next_x;
            for (int x = lo.x; x <= hi.x; x = next_x) {
                int begin;
                int end;
                row_span(x, hi.x, y, z, begin, end, next_x);
                for (int j = begin; j < end; ++j) {
                    vec3 d = p - texelFetch(u_position, texel(j), 0).xyz;
                    float q2 = dot(d, d) * (1.0 / (H * H));
                    if (q2 < 1.0) {
                        float w = 1.0 - q2;
                        sum += w * w * w;
                    }
                }
            }
        }
    }
    float rho = MASS * POLY6_COEF * sum;
    float ratio = rho / RHO0;
    float pressure = max(EOS_B * (pow(ratio, GAMMA) - 1.0), 0.0);
    v_density_pressure = vec2(rho, pressure);
}
#endif
