// Stage 1 (calcHash): the cell key of every particle, paired with its slot.  Slots N..P-1 pad
// the array to a power of two for the bitonic network with keys above every real key.
// defines: LOCAL_SIZE=256
#if defined VERTEX_SHADER || defined COMPUTE_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#include "grid_inc.glsl"
#pragma input vec4 u_position  // particles, domain-local
#pragma output uvec2 pair      // (cell key, slot)
uniform int u_count;  // particles
#if defined COMPUTE_SHADER
#include "compute_inc.glsl"
uniform int u_size;  // pairs (a power of two)
#endif
void main() {
    ELEMENT_INDEX(i, u_size);
    uvec2 pair = uvec2(0xffffffffu, uint(i));
    if (i < u_count) {
        vec3 p = AT(u_position, i).xyz;
        pair.x = uint(cell_key(cell_of(p)));
    }
    store_pair(i, pair);
}
#endif
