#version 310 es
// Step control, one level of a reduction tree: the largest particle speed |v| over FAN_IN
// elements per invocation, so N particles reduce to one value in log_FAN_IN(N) passes and only
// that value is ever read back (every few steps, never inside a step).
//
// A non-finite speed (NaN or inf) is counted apart in .y: GLSL leaves max() with a NaN operand
// undefined, so a NaN could otherwise vanish from the maximum.
#if defined VERTEX_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#define FAN_IN 16
uniform highp sampler2D u_source;  // velocities (xyz) on the first level, else (max, bad)
uniform int u_count;
uniform int u_first;
out vec2 v_speed;
void main() {
    int begin = gl_VertexID * FAN_IN;
    int end = min(begin + FAN_IN, u_count);
    float peak = 0.0;
    float bad = 0.0;
    for (int k = begin; k < end; ++k) {
        vec4 t = texelFetch(u_source, texel(k), 0);
        float speed = u_first == 1 ? length(t.xyz) : t.x;
        float flag = u_first == 1 ? ((isnan(speed) || isinf(speed)) ? 1.0 : 0.0) : t.y;
        if (flag == 0.0) {
            peak = max(peak, speed);
        }
        bad = max(bad, flag);
    }
    v_speed = vec2(peak, bad);
}
#endif
