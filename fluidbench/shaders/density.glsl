// Stage 5 (report section 2.2, first pass): SPH density rho_i = sum_j m W(|x_i - x_j|)
// over the query's cells, i itself included, plus the walls' share (walls_inc.glsl: the
// continuum's, or the sum over the fluid's mirror images), then the Tait pressure (clamped at
// zero).  W is poly6 or Wendland C2 (kernels_inc.glsl).  The compute twin (backend =
// "compute") is the same code, and also writes every particle's neighbour list
// (query_inc.glsl) for the force pass: at
// neighbours[i (NEAR_CAP + 1)] the count, then the first NEAR_CAP neighbours.
// defines: LOCAL_SIZE=256 NEAR_CAP=64
#if defined VERTEX_SHADER || defined COMPUTE_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#include "grid_inc.glsl"
#pragma input vec4 u_position fetch      // sorted particles
#pragma input int u_cell_start            // first sorted particle of each cell key
#pragma output vec2 density               // (rho, p) of each sorted particle
#pragma output int neighbours compute     // per particle: count, then NEAR_CAP neighbours
#if defined COMPUTE_SHADER
#include "compute_inc.glsl"
uniform int u_count;
#endif
#include "query_inc.glsl"
#include "kernels_inc.glsl"
#include "walls_inc.glsl"
void main() {
    ELEMENT_INDEX(i, u_count);
    vec3 p = FETCH(u_position, i).xyz;
    float sum = 0.0;
#if defined COMPUTE_SHADER
    int list = i * (NEAR_CAP + 1);
    int count = 0;
#endif
    FOR_EACH_CANDIDATE(p, j) {
        vec3 d = p - FETCH(u_position, j).xyz;
        float r2 = dot(d, d);
#if defined COMPUTE_SHADER
        bool near = NEAR(r2);
        if (near && count < NEAR_CAP) {
            neighbours[list + 1 + count] = j;
        }
        count += near ? 1 : 0;
#endif
        float q2 = r2 * (1.0 / (H * H));
        if (q2 < 1.0) {
            sum += density_shape(q2);
        }
    }
    sum += mirror_density_sum(p);
    float rho = MASS * DENSITY_COEF * sum + walls_density(p);
    float ratio = rho / RHO0;
    float pressure = max(EOS_B * (pow(ratio, GAMMA) - 1.0), 0.0);
    store_density(i, vec2(rho, pressure));
#if defined COMPUTE_SHADER
    neighbours[list] = count;
#endif
}
#endif
