#version 310 es
// Exclusive prefix sum of u_count uints in place, in blocks of 4 * LOCAL_SIZE values: each
// invocation sums its four, the work group scans the LOCAL_SIZE sums in shared memory
// (Hillis-Steele) and writes the block's total to block_sum; the host scans block_sum the
// same way and SCAN_ADD adds each block's offset (the three-kernel scan of the CUDA samples).
// defines: LOCAL_SIZE=256
#if defined COMPUTE_SHADER
precision highp float;
precision highp int;
layout(local_size_x = LOCAL_SIZE) in;
layout(std430, binding = 0) buffer Data { uint data[]; };
layout(std430, binding = 1) buffer Sums { uint block_sum[]; };
uniform int u_count;
#if defined SCAN_ADD
void main() {
    uint offset = block_sum[gl_WorkGroupID.x];
    int base = int(gl_GlobalInvocationID.x) * 4;
    for (int k = 0; k < 4; ++k) {
        if (base + k < u_count) {
            data[base + k] += offset;
        }
    }
}
#else
shared uint partial[LOCAL_SIZE];
void main() {
    int t = int(gl_LocalInvocationID.x);
    int base = int(gl_GlobalInvocationID.x) * 4;
    uint v0 = base < u_count ? data[base] : 0u;
    uint v1 = base + 1 < u_count ? data[base + 1] : 0u;
    uint v2 = base + 2 < u_count ? data[base + 2] : 0u;
    uint v3 = base + 3 < u_count ? data[base + 3] : 0u;
    uint total = v0 + v1 + v2 + v3;
    partial[t] = total;
    barrier();
    for (int offset = 1; offset < LOCAL_SIZE; offset <<= 1) {
        uint add = t >= offset ? partial[t - offset] : 0u;
        barrier();
        partial[t] += add;
        barrier();
    }
    uint before = partial[t] - total;
    if (base < u_count) data[base] = before;
    if (base + 1 < u_count) data[base + 1] = before + v0;
    if (base + 2 < u_count) data[base + 2] = before + v0 + v1;
    if (base + 3 < u_count) data[base + 3] = before + v0 + v1 + v2;
    if (t == LOCAL_SIZE - 1) {
        block_sum[gl_WorkGroupID.x] = partial[t];
    }
}
#endif
#endif
