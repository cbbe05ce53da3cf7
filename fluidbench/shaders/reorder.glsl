#version 310 es
// Gathers position, velocity and particle id into the sorted order, so that every cell's
// particles are contiguous in memory (CUDA's reorderDataAndFindCellStart, minus the start).
#if defined VERTEX_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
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
