// Gathers position, velocity and particle id into the sorted order, so that every cell's
// particles are contiguous in memory (CUDA's reorderDataAndFindCellStart, minus the start).
// defines: LOCAL_SIZE=256
#if defined VERTEX_SHADER || defined COMPUTE_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#pragma input uvec2 u_pairs     // sorted (cell key, slot)
#pragma input vec4 u_position exact  // in the order of the last sort: the state, at float32
#pragma input vec4 u_velocity exact
#pragma input int u_ids         // particle id of each slot
#pragma output vec4 position    // in sorted order
#pragma output vec4 velocity
#pragma output int id
#if defined COMPUTE_SHADER
#include "compute_inc.glsl"
uniform int u_count;
void main() {
    int i = invocation();
    if (i >= u_count) {
        return;
    }
    int slot = int(u_pairs[i].y);
    store_position(i, u_position[slot]);
    store_velocity(i, u_velocity[slot]);
    store_id(i, u_ids[slot]);
}
#else
void main() {
    int i = gl_VertexID;
    int slot = int(texelFetch(u_pairs, texel(i), 0).y);
    store_position(i, texelFetch(u_position, texel(slot), 0));
    store_velocity(i, texelFetch(u_velocity, texel(slot), 0));
    store_id(i, texelFetch(u_ids, texel(slot), 0).r);
}
#endif
#endif
