// Exclusive prefix sum of u_count uints in place, in blocks of PER_THREAD * LOCAL_SIZE values:
// each invocation scans its PER_THREAD consecutive values serially, the work group scans the
// LOCAL_SIZE sums in shared memory (Hillis-Steele) and writes the block's total to block_sum;
// the host scans block_sum the same way and SCAN_ADD adds each block's offset (the
// three-kernel scan of the CUDA samples).  Many values per invocation keep the barriers few,
// which is what a compute shader on llvmpipe pays for.
// defines: LOCAL_SIZE=256 PER_THREAD=16
#if defined COMPUTE_SHADER
precision highp float;
precision highp int;
layout(local_size_x = LOCAL_SIZE) in;
#pragma buffer uint data        // scanned in place
#pragma buffer uint block_sum   // one total per work group
uniform int u_count;
#if defined SCAN_ADD
void main() {
    uint offset = block_sum[gl_WorkGroupID.x];
    int base = int(gl_GlobalInvocationID.x) * PER_THREAD;
    int end = min(base + PER_THREAD, u_count);
    for (int k = base; k < end; ++k) {
        data[k] += offset;
    }
}
#else
shared uint partial[LOCAL_SIZE];
void main() {
    int t = int(gl_LocalInvocationID.x);
    int base = int(gl_GlobalInvocationID.x) * PER_THREAD;
    int end = min(base + PER_THREAD, u_count);
    uint total = 0u;
    for (int k = base; k < end; ++k) {
        total += data[k];
    }
    partial[t] = total;
    barrier();
    for (int offset = 1; offset < LOCAL_SIZE; offset <<= 1) {
        uint add = t >= offset ? partial[t - offset] : 0u;
        barrier();
        partial[t] += add;
        barrier();
    }
    uint running = partial[t] - total;
    for (int k = base; k < end; ++k) {
        uint v = data[k];
        data[k] = running;
        running += v;
    }
    if (t == LOCAL_SIZE - 1) {
        block_sum[gl_WorkGroupID.x] = partial[t];
    }
}
#endif
#endif
