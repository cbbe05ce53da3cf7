// Field reuse in vertex passes: every particle id's reference, the position and density it
// had when it last counted as changed (reuse_inc.glsl), kept by id because slots change with
// every sort.  u_all (the first evaluation, when every sample is computed) makes every
// particle's present state its reference.
#if defined VERTEX_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#include "reuse_inc.glsl"
#pragma input uvec4 u_slots        // x: the slot of each particle id (reuse_scatter.glsl)
#pragma input vec4 u_position
#pragma input vec2 u_density
#pragma input vec4 u_reference     // by particle id: x and rho when it last changed
#pragma output vec4 reference      // the same, after this evaluation
uniform float u_eps;
uniform bool u_all;
void main() {
    int k = gl_VertexID;
    int slot = int(texelFetch(u_slots, texel(k), 0).x);
    vec4 now = vec4(texelFetch(u_position, texel(slot), 0).xyz,
                    texelFetch(u_density, texel(slot), 0).x);
    vec4 was = texelFetch(u_reference, texel(k), 0);
    store_reference(k, (u_all || reuse_changed(now.xyz, now.w, was, u_eps)) ? now : was);
}
#endif
