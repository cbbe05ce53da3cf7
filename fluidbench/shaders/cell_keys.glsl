#version 310 es
// Stage 1 (calcHash): the cell key of every particle, paired with its slot.  Slots N..P-1 pad
// the array to a power of two for the bitonic network with keys above every real key.
// defines: LOCAL_SIZE=256
#if defined VERTEX_SHADER || defined COMPUTE_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#include "grid_inc.glsl"
uniform int u_count;  // particles
#if defined COMPUTE_SHADER
#include "compute_inc.glsl"
layout(std430, binding = 0) readonly buffer Position { vec4 u_position[]; };
layout(std430, binding = 1) writeonly buffer Pairs { uvec2 pairs[]; };
uniform int u_size;  // pairs (a power of two)
#else
uniform highp sampler2D u_position;
flat out uvec2 v_pair;
#endif
void main() {
    ELEMENT_INDEX(i, u_size);
    uvec2 pair = uvec2(0xffffffffu, uint(i));
    if (i < u_count) {
        vec3 p = AT(u_position, i).xyz;
        pair.x = uint(cell_key(cell_of(p)));
    }
#if defined COMPUTE_SHADER
    pairs[i] = pair;
#else
    v_pair = pair;
#endif
}
#endif
