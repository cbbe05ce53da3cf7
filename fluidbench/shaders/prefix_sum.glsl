// One step of an inclusive prefix sum by recursive doubling (Hillis and Steele 1986), the scan
// vertex passes can do: sum[i] = value[i] + value[i - u_step], the whole array at once, for
// u_step = 1, 2, 4, ... below the count; after the last step element i holds the sum of
// elements 0 .. i.  log2(n) passes of n invocations: more work than the compute scan's
// work-efficient tree (scan.glsl), but every pass writes only its own element, which is all
// transform feedback allows.
#if defined VERTEX_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#pragma input uint u_values
#pragma output uint sum
uniform int u_step;
void main() {
    int i = gl_VertexID;
    uint value = texelFetch(u_values, texel(i), 0).x;
    if (i >= u_step) {
        value += texelFetch(u_values, texel(i - u_step), 0).x;
    }
    v_sum = value;
}
#endif
