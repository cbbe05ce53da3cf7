// The bitonic network of bitonic_step.glsl as compute kernels, in place on a storage buffer of
// (key, slot) pairs (the compute-backend and incremental sorts).  One invocation per compare-
// exchange; every stage's steps with a compare distance below the work group's block of
// 2 * LOCAL_SIZE elements run in shared memory in one dispatch (LOCAL_SORT: all stages up to
// the block size; LOCAL_MERGE: the tail of stage u_k), so a sort of P pairs needs about
// log2(P / block)^2 / 2 dispatches instead of log2(P)^2 / 2.  The network, and so the
// result, is the same as the vertex-shader sort's.
// defines: LOCAL_SIZE=256
#if defined COMPUTE_SHADER
precision highp int;
#include "compute_inc.glsl"
#pragma buffer uvec2 pairs  // sorted in place
uniform int u_count;  // compare-exchanges (global step) or elements (local kernels)
uniform int u_k;      // size of the bitonic sequences being merged
uniform int u_j;      // compare distance (global step)

bool before(uvec2 a, uvec2 b) {
    return a.x < b.x || (a.x == b.x && a.y < b.y);
}

// the element index of compare-exchange t at distance j: t with a zero bit inserted at j
int lower_of(int t, int j) {
    return ((t & ~(j - 1)) << 1) | (t & (j - 1));
}

#if defined LOCAL_SORT || defined LOCAL_MERGE
shared uvec2 block[2 * LOCAL_SIZE];

void exchange(int base, int t, int k, int j) {
    int i = lower_of(t, j);
    uvec2 a = block[i];
    uvec2 b = block[i + j];
    if (before(b, a) == (((base + i) & k) == 0)) {
        block[i] = b;
        block[i + j] = a;
    }
}

void main() {
    int group = int(gl_WorkGroupID.x + gl_WorkGroupID.y * gl_NumWorkGroups.x);
    int base = group * 2 * LOCAL_SIZE;
    int t = int(gl_LocalInvocationID.x);
    block[t] = pairs[base + t];
    block[t + LOCAL_SIZE] = pairs[base + t + LOCAL_SIZE];
    barrier();
#if defined LOCAL_SORT
    for (int k = 2; k <= 2 * LOCAL_SIZE; k <<= 1) {
        for (int j = k >> 1; j > 0; j >>= 1) {
            exchange(base, t, k, j);
            barrier();
        }
    }
#else
    for (int j = LOCAL_SIZE; j > 0; j >>= 1) {
        exchange(base, t, u_k, j);
        barrier();
    }
#endif
    pairs[base + t] = block[t];
    pairs[base + t + LOCAL_SIZE] = block[t + LOCAL_SIZE];
}
#else
void main() {
    int t = invocation();
    if (t >= u_count) {
        return;
    }
    int i = lower_of(t, u_j);
    uvec2 a = pairs[i];
    uvec2 b = pairs[i + u_j];
    if (before(b, a) == ((i & u_k) == 0)) {
        pairs[i] = b;
        pairs[i + u_j] = a;
    }
}
#endif
#endif
