// Field reuse in vertex passes (stages/field.py FieldReuseVertex; WebGL2 has no atomics or
// storage buffers): the rasteriser scatters the cells a changed particle is or was in.  Two
// points per particle slot k, drawn only when it changed by more than u_eps since its
// reference (reuse_inc.glsl; the reorder keeps the references in slot order): each writes 1
// at the texel of its cell (a cell's linear index) in an integer framebuffer laid out as an
// array is (element i at texel(i)), which a read-back on the GPU (gl.py Scatter.read) makes
// the array of marks.  A particle that did not change draws nothing: its points lie beyond
// the far plane, where the clipper drops them.
#if defined VERTEX_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#include "grid_inc.glsl"
#include "reuse_inc.glsl"
#pragma input vec4 u_position
#pragma input vec2 u_density
#pragma input vec4 u_reference     // by slot: x and rho when the particle last changed
uniform float u_eps;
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
    vec3 x = texelFetch(u_position, texel(k), 0).xyz;
    float rho = texelFetch(u_density, texel(k), 0).x;
    vec4 was = texelFetch(u_reference, texel(k), 0);
    if (!reuse_changed(x, rho, was, u_eps)) {
        gl_Position = NOWHERE;
        return;
    }
    ivec3 c = cell_of((gl_VertexID & 1) == 0 ? x : was.xyz);
    gl_Position = at_element(c.x + CELLS.x * (c.y + CELLS.y * c.z));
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
