#version 310 es
// Stage 1 (calcHash): the cell key of every particle, paired with its slot.  Slots N..P-1 pad
// the array to a power of two for the bitonic network with keys above every real key.
#if defined VERTEX_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#include "grid_inc.glsl"
uniform highp sampler2D u_position;
uniform int u_count;
flat out uvec2 v_pair;
void main() {
    int i = gl_VertexID;
    if (i < u_count) {
        vec3 p = texelFetch(u_position, texel(i), 0).xyz;
        v_pair = uvec2(uint(cell_key(cell_of(p))), uint(i));
    } else {
        v_pair = uvec2(0xffffffffu, uint(i));
    }
}
#endif
