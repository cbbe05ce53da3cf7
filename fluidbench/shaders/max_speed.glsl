// Step control, one level of a reduction tree: the largest particle speed |v| over FAN_IN
// elements per invocation, so N particles reduce to one value in log_FAN_IN(N) passes and only
// that value is ever read back (every few steps, never inside a step).
//
// A non-finite speed (NaN or inf) is counted apart in .y: GLSL leaves max() with a NaN operand
// undefined, so a NaN could otherwise vanish from the maximum.
// defines: FAN_IN=16
// (FAN_IN comes from stages/step_control.py, which sizes the levels of the tree)
#if defined VERTEX_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#pragma input vec4 u_source  // velocities on the first level, else (max, bad)
#pragma output vec2 speed    // (max |v|, non-finite count) over FAN_IN elements
uniform int u_count;
uniform int u_first;
void main() {
    int begin = gl_VertexID * FAN_IN;
    int end = min(begin + FAN_IN, u_count);
    float peak = 0.0;
    float bad = 0.0;
    for (int k = begin; k < end; ++k) {
        vec4 t = texelFetch(u_source, texel(k), 0);
        // first level: the velocity's own speed, or the speed before a wall took its normal
        // component, which the force pass leaves in w (whichever is larger)
        float own = length(t.xyz);
        float speed = u_first == 1 ? max(own, t.w) : t.x;
        bool broken = isnan(own) || isinf(own) || isnan(t.w) || isinf(t.w);
        float flag = u_first == 1 ? (broken ? 1.0 : 0.0) : t.y;
        if (flag == 0.0) {
            peak = max(peak, speed);
        }
        bad = max(bad, flag);
    }
    store_speed(gl_VertexID, vec2(peak, bad));
}
#endif
