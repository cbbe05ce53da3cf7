// Gathers one array a stage keeps per particle (field reuse's references) into the order of
// the sorted pairs, beside the reorder of position, velocity and id (reorder.glsl), so that
// it stays in slot order as the particles do.
// defines: LOCAL_SIZE=256
#if defined VERTEX_SHADER || defined COMPUTE_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#pragma input uvec2 u_pairs     // sorted (cell key, slot)
#pragma input vec4 u_array      // in the order of the last sort
#pragma output vec4 array       // in sorted order
#if defined COMPUTE_SHADER
#include "compute_inc.glsl"
uniform int u_count;
void main() {
    int i = invocation();
    if (i >= u_count) {
        return;
    }
    store_array(i, u_array[int(u_pairs[i].y)]);
}
#else
void main() {
    int i = gl_VertexID;
    store_array(i, texelFetch(u_array, texel(int(texelFetch(u_pairs, texel(i), 0).y)), 0));
}
#endif
#endif
