#version 310 es
// Stage 3: cell_start[c] = the first sorted slot whose key is >= c, one invocation per cell
// key (and one more, which yields N), each a binary search (report section 2.1).
// defines: LOCAL_SIZE=256
#if defined VERTEX_SHADER || defined COMPUTE_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
uniform int u_count;  // particles
#if defined COMPUTE_SHADER
#include "compute_inc.glsl"
layout(std430, binding = 0) readonly buffer Pairs { uvec2 u_pairs[]; };
layout(std430, binding = 1) writeonly buffer CellStart { int cell_start[]; };
uniform int u_keys;  // entries of cell_start
#else
uniform highp usampler2D u_pairs;
flat out int v_start;
#endif
void main() {
#if defined COMPUTE_SHADER
    int c = invocation();
    if (c >= u_keys) {
        return;
    }
    uint key = uint(c);
#else
    uint key = uint(gl_VertexID);
#endif
    int lo = 0;
    int hi = u_count;
    while (lo < hi) {
        int mid = (lo + hi) >> 1;
        if (AT(u_pairs, mid).x < key) {
            lo = mid + 1;
        } else {
            hi = mid;
        }
    }
#if defined COMPUTE_SHADER
    cell_start[c] = lo;
#else
    v_start = lo;
#endif
}
#endif
