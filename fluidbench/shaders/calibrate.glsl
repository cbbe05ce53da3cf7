// A pass with no inputs, used once to check whether the driver's timer queries are real.
#if defined VERTEX_SHADER
precision highp float;
#pragma output vec4 value
void main() {
    float x = float(gl_VertexID);
    store_value(gl_VertexID, vec4(sin(x), cos(x), x, 1.0));
}
#endif
