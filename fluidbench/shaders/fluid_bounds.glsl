// The particles' bounding box (domain-local), reduced on the GPU.  Positions are >= 0 (the
// walls clamp them into [0, EXTENT]); a negative value (-0.0 included) counts as 0.  The
// result reads as two float texels (min xyz, max xyz): the step control reads them to compile
// out the walls the fluid cannot reach, and the field (bounds = "fluid") skips the samples
// beyond h of the box.
//
// The vertex pass (the report's GLES 3.0 path, WebGL2's) is one level of a reduction tree, as
// max_speed.glsl: invocation 2 g + side takes group g's FAN_IN elements of the level below and
// writes their minimum (side 0) or maximum (side 1), so the last level, one group, writes the
// box itself.  The compute twin does it in one dispatch: each invocation takes FAN_IN
// particles, a work group reduces its invocations' boxes in shared memory and merges its box
// into the result with one atomicMin/atomicMax per coordinate; for non-negative floats the
// order of their bit patterns as uints is their order as floats, so the atomics work on
// floatBitsToUint, and the host resets the result (min = FLT_MAX, max = 0) before the pass.
// Both give the same bits: a minimum and a maximum round nothing.
// defines: LOCAL_SIZE=256 FAN_IN=16
// (FAN_IN comes from stages/step_control.py)
#if defined VERTEX_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#pragma input vec4 u_source vertex  // positions on the first level, else the boxes below
#pragma output vec4 box vertex      // element 2 g: the minimum of group g, 2 g + 1: its maximum
uniform int u_count;                // elements of the level below (particles, or groups)
uniform int u_first;
void main() {
    int group = gl_VertexID >> 1;
    int side = gl_VertexID & 1;
    int begin = group * FAN_IN;
    int end = min(begin + FAN_IN, u_count);
    vec3 lo = vec3(3.40282347e38);  // FLT_MAX
    vec3 hi = vec3(0.0);
    for (int k = begin; k < end; ++k) {
        if (u_first == 1) {
            vec3 p = texelFetch(u_source, texel(k), 0).xyz;
            p = mix(p, vec3(0.0), lessThanEqual(p, vec3(0.0)));  // -0.0 <= 0.0 too
            lo = min(lo, p);
            hi = max(hi, p);
        } else {
            lo = min(lo, texelFetch(u_source, texel(2 * k), 0).xyz);
            hi = max(hi, texelFetch(u_source, texel(2 * k + 1), 0).xyz);
        }
    }
    store_box(gl_VertexID, vec4(side == 0 ? lo : hi, 0.0));
}
#elif defined COMPUTE_SHADER
precision highp float;
precision highp int;
#include "compute_inc.glsl"
#pragma input vec4 position compute
#pragma buffer uint bounds  // 8 words: min xyz _, max xyz _
uniform int u_count;
shared uvec3 lo_shared[LOCAL_SIZE];
shared uvec3 hi_shared[LOCAL_SIZE];

uvec3 as_bits(vec3 p) {
    uvec3 bits = floatBitsToUint(p);
    return mix(bits, uvec3(0u), greaterThanEqual(bits, uvec3(0x80000000u)));
}

void main() {
    int begin = invocation() * FAN_IN;
    int end = min(begin + FAN_IN, u_count);
    uvec3 lo = uvec3(0x7f7fffffu);  // FLT_MAX
    uvec3 hi = uvec3(0u);
    for (int k = begin; k < end; ++k) {
        uvec3 bits = as_bits(position[k].xyz);
        lo = min(lo, bits);
        hi = max(hi, bits);
    }
    uint local = gl_LocalInvocationIndex;
    lo_shared[local] = lo;
    hi_shared[local] = hi;
    barrier();
    for (uint stride = uint(LOCAL_SIZE) / 2u; stride > 0u; stride /= 2u) {
        if (local < stride) {
            lo_shared[local] = min(lo_shared[local], lo_shared[local + stride]);
            hi_shared[local] = max(hi_shared[local], hi_shared[local + stride]);
        }
        barrier();
    }
    if (local == 0u && lo_shared[0].x <= hi_shared[0].x) {
        for (int axis = 0; axis < 3; ++axis) {
            atomicMin(bounds[axis], lo_shared[0][axis]);
            atomicMax(bounds[4 + axis], hi_shared[0][axis]);
        }
    }
}
#endif
