// The incremental sort's vertex-pass form, the split: a pass writes only its own element, so
// element j of each list finds the pair it holds by a binary search of the inclusive prefix
// sum of the moved flags (u_scan: u_scan[n - 1] = M pairs moved).  MOVED: element j < M is the
// j-th moved pair (the first i with scan[i] > j), the rest up to the network's size padding;
// KEPT: element j < n - M is the j-th pair that did not move (the first i with
// i + 1 - scan[i] > j).  When more than u_limit moved, every pair counts as moved (the full
// sort, the fallback): MOVED copies them all and KEPT is not run.
// defines: MOVED=1
#if defined VERTEX_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#pragma input uvec2 u_pairs  // (cell key, slot) in slot order, padded to a power of two
#pragma input uint u_scan    // inclusive prefix sum of the moved flags
#pragma output uvec2 pair
uniform int u_n;      // particles
uniform int u_limit;  // most moved pairs the repair takes
const uint PAD = 0xffffffffu;

// how many of the first i + 1 pairs the list takes
int taken(int i) {
    int moved = int(texelFetch(u_scan, texel(i), 0).x);
#if defined MOVED
    return moved;
#elif defined KEPT
    return i + 1 - moved;
#else
#error "define MOVED or KEPT"
#endif
}

void main() {
    int j = gl_VertexID;
    int m = int(texelFetch(u_scan, texel(u_n - 1), 0).x);
#if defined MOVED
    if (m > u_limit) {
        v_pair = texelFetch(u_pairs, texel(j), 0).xy;  // the full sort: every pair, padded
        return;
    }
    if (j >= m) {
        v_pair = uvec2(PAD, PAD);  // after every real pair
        return;
    }
#else
    if (j >= u_n - m) {
        v_pair = uvec2(PAD, PAD);  // never read: the merge takes n - M kept pairs
        return;
    }
#endif
    // the first i with taken(i) > j: taken rises by 0 or 1 from one i to the next
    int lo = 0;
    int hi = u_n - 1;
    while (lo < hi) {
        int mid = (lo + hi) >> 1;
        if (taken(mid) > j) {
            hi = mid;
        } else {
            lo = mid + 1;
        }
    }
    v_pair = texelFetch(u_pairs, texel(lo), 0).xy;
}
#endif
