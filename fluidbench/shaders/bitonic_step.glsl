// Passes of the bitonic network (report section 2.1).  One pass applies LEVELS consecutive
// compare-exchange steps of one merge stage: the 2^LEVELS elements that those steps mix form a
// group whose indices differ only in bits u_shift .. u_shift + LEVELS - 1, so every invocation
// loads its group, runs the steps in registers and keeps its own element.  With LEVELS = 1
// this is the textbook one-step pass; fusing steps divides the number of passes (each a full
// transform-feedback round trip) while the network, and so the result, stays the same.
// Pairs order by (key, slot), which makes the result deterministic when keys are equal.
// defines: LEVELS=2
// The compare-exchanges are spelled out: llvmpipe keeps a dynamically indexed local array in
// memory, which costs more than the passes saved.
#if defined VERTEX_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#pragma input uvec2 u_pairs
#pragma output uvec2 pair  // the element this invocation keeps
uniform int u_k;      // size of the bitonic sequences being merged
uniform int u_shift;  // log2 of the smallest compare distance of this pass

bool ascending;

uvec2 load(int base, int t) {
    return texelFetch(u_pairs, texel(base | (t << u_shift)), 0).xy;
}

// after the exchange a holds the element that belongs first in the merge direction
void exchange(inout uvec2 a, inout uvec2 b) {
    bool b_first = b.x < a.x || (b.x == a.x && b.y < a.y);
    if (b_first == ascending) {
        uvec2 t = a;
        a = b;
        b = t;
    }
}

void main() {
    int i = gl_VertexID;
    int base = i & ~(((1 << LEVELS) - 1) << u_shift);
    int own = (i >> u_shift) & ((1 << LEVELS) - 1);
    // the k bit lies above every bit the group varies, so one direction serves the group
    ascending = (i & u_k) == 0;
    uvec2 g0 = load(base, 0);
    uvec2 g1 = load(base, 1);
#if LEVELS == 1
    exchange(g0, g1);
    v_pair = own == 0 ? g0 : g1;
#elif LEVELS == 2
    uvec2 g2 = load(base, 2);
    uvec2 g3 = load(base, 3);
    exchange(g0, g2);
    exchange(g1, g3);
    exchange(g0, g1);
    exchange(g2, g3);
    v_pair = own < 2 ? (own == 0 ? g0 : g1) : (own == 2 ? g2 : g3);
#else
#error "LEVELS must be 1 or 2"
#endif
}
#endif
