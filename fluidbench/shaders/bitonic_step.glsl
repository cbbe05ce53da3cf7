#version 310 es
// One pass of the bitonic network (report section 2.1): every element compares itself with
// its partner i ^ j and keeps the smaller or larger (key, slot) pair.  Ordering by slot too
// makes the result deterministic when keys are equal.
#if defined VERTEX_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
uniform highp usampler2D u_pairs;
uniform int u_k;  // size of the bitonic sequences being merged
uniform int u_j;  // compare distance
flat out uvec2 v_pair;
bool less(uvec2 a, uvec2 b) {
    return a.x < b.x || (a.x == b.x && a.y < b.y);
}
void main() {
    int i = gl_VertexID;
    int partner = i ^ u_j;
    uvec2 mine = texelFetch(u_pairs, texel(i), 0).xy;
    uvec2 other = texelFetch(u_pairs, texel(partner), 0).xy;
    bool ascending = (i & u_k) == 0;
    bool keep_min = (i < partner) == ascending;
    bool other_first = less(other, mine);
    v_pair = (keep_min == other_first) ? other : mine;
}
#endif
