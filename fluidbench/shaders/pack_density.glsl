#version 310 es
// The compute force pass's copy of the density pass's results: (rho, p) of every particle
// into the w of its position and velocity (their buffers; the host then syncs the textures the
// force pass reads as images), so that its neighbour loop reads a neighbour in two loads.
// defines: LOCAL_SIZE=256
#if defined COMPUTE_SHADER
precision highp float;
precision highp int;
#include "compute_inc.glsl"
layout(std430, binding = 0) readonly buffer Density { vec2 u_density[]; };
layout(std430, binding = 1) buffer Position { vec4 position[]; };
layout(std430, binding = 2) buffer Velocity { vec4 velocity[]; };
uniform int u_count;
void main() {
    int i = invocation();
    if (i >= u_count) {
        return;
    }
    vec2 rho_p = u_density[i];
    position[i].w = rho_p.x;
    velocity[i].w = rho_p.y;
}
#endif
