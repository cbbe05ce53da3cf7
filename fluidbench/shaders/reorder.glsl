#version 310 es
// Gathers position, velocity and particle id into the sorted order, so that every cell's
// particles are contiguous in memory (CUDA's reorderDataAndFindCellStart, minus the start).
// defines: LOCAL_SIZE=256
#if defined VERTEX_SHADER || defined COMPUTE_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#if defined COMPUTE_SHADER
#include "compute_inc.glsl"
layout(std430, binding = 0) readonly buffer Pairs { uvec2 u_pairs[]; };
layout(std430, binding = 1) readonly buffer Position { vec4 u_position[]; };
layout(std430, binding = 2) readonly buffer Velocity { vec4 u_velocity[]; };
layout(std430, binding = 3) readonly buffer Ids { int u_ids[]; };
layout(std430, binding = 4) writeonly buffer NewPosition { vec4 new_position[]; };
layout(std430, binding = 5) writeonly buffer NewVelocity { vec4 new_velocity[]; };
layout(std430, binding = 6) writeonly buffer NewIds { int new_ids[]; };
uniform int u_count;
void main() {
    int i = invocation();
    if (i >= u_count) {
        return;
    }
    int slot = int(u_pairs[i].y);
    new_position[i] = u_position[slot];
    new_velocity[i] = u_velocity[slot];
    new_ids[i] = u_ids[slot];
}
#else
uniform highp usampler2D u_pairs;
uniform highp sampler2D u_position;
uniform highp sampler2D u_velocity;
uniform highp isampler2D u_ids;
out vec4 v_position;
out vec4 v_velocity;
flat out int v_id;
void main() {
    int slot = int(texelFetch(u_pairs, texel(gl_VertexID), 0).y);
    v_position = texelFetch(u_position, texel(slot), 0);
    v_velocity = texelFetch(u_velocity, texel(slot), 0);
    v_id = texelFetch(u_ids, texel(slot), 0).r;
}
#endif
#endif
