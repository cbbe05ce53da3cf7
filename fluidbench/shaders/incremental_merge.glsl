// The incremental sort's vertex-pass form, the merge: element k of the merge of the kept
// pairs (in slot order, so sorted: the particles sit in the order of the last sort) with the
// moved ones (sorted by the bitonic network).  A pass writes only its own element, so each
// finds which it is by the merge path (Green, McColl and Bader 2012): a binary search along
// the diagonal k for how many of the first k outputs are kept pairs.  Its key becomes slot k's
// previous key (the next step's particle in slot k is this one).  Above n the padding stays.
#if defined VERTEX_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#pragma input uvec2 u_pairs         // the sort's input: its padding above n
#pragma input uint u_scan           // inclusive prefix sum of the moved flags
#pragma input uvec2 u_kept          // n - M pairs, sorted
#pragma input uvec2 u_moved         // M pairs, sorted
#pragma output uvec2 pair           // the sorted pairs
#pragma output uint previous_key    // by slot, for the next sort
uniform int u_n;
uniform int u_limit;
const uint PAD = 0xffffffffu;

bool before(uvec2 a, uvec2 b) {
    return a.x < b.x || (a.x == b.x && a.y < b.y);
}

uvec2 kept(int i) {
    return texelFetch(u_kept, texel(i), 0).xy;
}

uvec2 moved(int i) {
    return texelFetch(u_moved, texel(i), 0).xy;
}

void main() {
    int k = gl_VertexID;
    if (k >= u_n) {
        v_pair = texelFetch(u_pairs, texel(k), 0).xy;
        v_previous_key = PAD;
        return;
    }
    int m_moved = int(texelFetch(u_scan, texel(u_n - 1), 0).x);
    int m = m_moved > u_limit ? u_n : m_moved;  // the fallback sorted every pair
    int n_kept = u_n - m;
    // i kept and k - i moved pairs come before element k
    int lo = max(0, k - m);
    int hi = min(k, n_kept);
    while (lo < hi) {
        int mid = (lo + hi) >> 1;
        if (before(kept(mid), moved(k - 1 - mid))) {
            lo = mid + 1;
        } else {
            hi = mid;
        }
    }
    int i = lo;
    bool from_kept = i < n_kept && (k - i >= m || before(kept(i), moved(k - i)));
    uvec2 v = from_kept ? kept(i) : moved(k - i);
    v_pair = v;
    v_previous_key = v.x;
}
#endif
