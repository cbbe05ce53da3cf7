// The incremental sort's vertex-pass form (WebGL2's: stages/sort.py IncrementalSortVertex),
// first pass: particles stay in the order of the last sort, so pair i = (key, i) is flagged
// when its key differs from the key slot i had then (u_previous_key, written by the merge).
#if defined VERTEX_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#pragma input uvec2 u_pairs        // (cell key, slot) in slot order, as the keys pass wrote them
#pragma input uint u_previous_key  // by slot: the key of the last sort
#pragma output uint flag           // 1 where the key changed
void main() {
    int i = gl_VertexID;
    uint key = texelFetch(u_pairs, texel(i), 0).x;
    v_flag = key != texelFetch(u_previous_key, texel(i), 0).x ? 1u : 0u;
}
#endif
