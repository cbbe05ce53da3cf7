// Stage 3: cell_start[c] = the first sorted slot whose key is >= c, one invocation per cell
// key (and one more, which yields N), each a binary search (report section 2.1).
// defines: LOCAL_SIZE=256
#if defined VERTEX_SHADER || defined COMPUTE_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#pragma input uvec2 u_pairs    // sorted (cell key, slot)
#pragma output int cell_start  // first slot of each key, one entry per key plus one
uniform int u_count;  // particles
#if defined COMPUTE_SHADER
#include "compute_inc.glsl"
uniform int u_keys;  // entries of cell_start
#endif
void main() {
    ELEMENT_INDEX(c, u_keys);
    uint key = uint(c);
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
    store_cell_start(c, lo);
}
#endif
