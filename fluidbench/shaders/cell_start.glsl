#version 310 es
// Stage 3: cell_start[c] = the first sorted slot whose key is >= c, one invocation per cell
// key (and one more, which yields N), each a binary search (report section 2.1).
#if defined VERTEX_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
uniform highp usampler2D u_pairs;
uniform int u_count;
flat out int v_start;
void main() {
    uint key = uint(gl_VertexID);
    int lo = 0;
    int hi = u_count;
    while (lo < hi) {
        int mid = (lo + hi) >> 1;
        if (texelFetch(u_pairs, texel(mid), 0).x < key) {
            lo = mid + 1;
        } else {
            hi = mid;
        }
    }
    v_start = lo;
}
#endif
