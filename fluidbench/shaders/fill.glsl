// data[i] = u_value for i < u_count: clears counters on the GPU (no host upload per step).
// defines: LOCAL_SIZE=256
#if defined COMPUTE_SHADER
precision highp int;
#include "compute_inc.glsl"
#pragma output uint data
uniform int u_count;
uniform uint u_value;
void main() {
    int i = invocation();
    if (i < u_count) {
        data[i] = u_value;
    }
}
#endif
