// Field reuse in vertex passes (stages/field.py FieldReuseVertex; WebGL2 has no atomics or
// storage buffers): the rasteriser scatters.  Each invocation draws at most one point into an
// integer framebuffer laid out as an array is (element i at texel(i)); a read-back on the GPU
// (gl.py Scatter.read) then makes it an array the next passes read.
// By default, the slots: slot i writes i at the texel of its particle id, the slot of every
// id (the inverse of the sorts' permutation), so the reference can be kept by particle id.
// MARK_CELLS: two points per particle id k, drawn only when it changed by more than u_eps
// since its reference (reuse_inc.glsl): 1 at the cell it is in and at the cell it was in (a
// cell's linear index).  A particle that did not change draws nothing: its points lie beyond
// the far plane, where the clipper drops them.
// defines: MARK_CELLS=1
#if defined VERTEX_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#include "grid_inc.glsl"
#include "reuse_inc.glsl"
#if defined MARK_CELLS
#pragma input uvec4 u_slots        // x: the slot of each particle id, read back
#pragma input vec4 u_position
#pragma input vec2 u_density
#pragma input vec4 u_reference     // by particle id: x and rho when it last changed
uniform float u_eps;
#else
#pragma input int u_ids            // particle id of each slot
#endif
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
#if defined MARK_CELLS
    v_value = 1u;
    int k = gl_VertexID >> 1;
    int slot = int(texelFetch(u_slots, texel(k), 0).x);
    vec3 x = texelFetch(u_position, texel(slot), 0).xyz;
    float rho = texelFetch(u_density, texel(slot), 0).x;
    vec4 was = texelFetch(u_reference, texel(k), 0);
    if (!reuse_changed(x, rho, was, u_eps)) {
        gl_Position = NOWHERE;
        return;
    }
    ivec3 c = cell_of((gl_VertexID & 1) == 0 ? x : was.xyz);
    gl_Position = at_element(c.x + CELLS.x * (c.y + CELLS.y * c.z));
#else
    v_value = uint(gl_VertexID);
    gl_Position = at_element(texelFetch(u_ids, texel(gl_VertexID), 0).x);
#endif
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
