// Field reuse in vertex passes (stages/field.py FieldReuseVertex; WebGL2 has no atomics or
// storage buffers): the rasteriser scatters the cells a changed particle is or was in.  Two
// points per particle slot k, drawn only when the reference pass (reuse_reference.glsl, run
// first: the one place a particle is judged changed) gave it a new reference: each writes 1
// at the texel of its cell, the new reference's or the old one's (a cell's linear index), in
// an integer framebuffer laid out as an array is (element i at texel(i)), which a read-back
// on the GPU (gl.py Scatter.read) makes the array of marks.  A particle whose reference is
// kept draws nothing: its points lie beyond the far plane, where the clipper drops them.
#if defined VERTEX_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#include "grid_inc.glsl"
#pragma input vec4 u_reference     // by slot: x and rho when the particle last changed, before
#pragma input vec4 u_updated       //   and after this evaluation's reference pass
uniform ivec2 u_size;              // the framebuffer's texels: as wide as the array's texture
flat out highp uint v_value;

const vec4 NOWHERE = vec4(0.0, 0.0, 2.0, 1.0);

// the clip position of the centre of element i's texel
vec4 at_element(int i) {
    vec2 t = (vec2(texel(i)) + 0.5) / vec2(u_size);
    return vec4(2.0 * t - 1.0, 0.0, 1.0);
}

void main() {
    gl_PointSize = 1.0;
    v_value = 1u;
    int k = gl_VertexID >> 1;
    vec4 was = texelFetch(u_reference, texel(k), 0);
    vec4 now = texelFetch(u_updated, texel(k), 0);
    if (all(equal(now, was))) {  // kept: bit for bit the same (a changed one differs)
        gl_Position = NOWHERE;
        return;
    }
    ivec3 c = cell_of((gl_VertexID & 1) == 0 ? now.xyz : was.xyz);
    gl_Position = at_element(cell_index(c));
}
#elif defined FRAGMENT_SHADER
precision highp float;
precision highp int;
flat in highp uint v_value;
out highp uint f_value;
void main() {
    f_value = v_value;
}
#endif
