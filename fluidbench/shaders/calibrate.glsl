#version 310 es
// A pass with no inputs, used once to check whether the driver's timer queries are real.
#if defined VERTEX_SHADER
precision highp float;
out vec4 v_out;
void main() {
    float x = float(gl_VertexID);
    v_out = vec4(sin(x), cos(x), x, 1.0);
}
#endif
