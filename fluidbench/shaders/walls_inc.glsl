// The domain's six walls as a continuum of fluid mirrored beyond them (pressure mirroring as
// in Akinci et al. 2012, integrated analytically for a planar wall), so a particle next to a
// wall sees the density and the pressure push of the fluid that is missing there.  Without
// this, particles on the floor have half their neighbours, must be compressed twofold to carry
// the column above them, and a resting column collapses.  The closed forms, in q = d / h for a
// particle at distance d from a wall, are derived in fluidbench/kernels.py.
//
// WALLS is a mask of the walls the fluid can reach before the host next looks (bit 2a: the
// wall at 0 on axis a, bit 2a + 1: the wall at EXTENT[a]; kernels.walls_within): the others
// are compiled out, and with WALLS = 0 so is every wall term.  A wall beyond h adds exactly
// nothing (both forms return 0 there), so a compiled-out wall changes no result.
#ifndef WALLS
#define WALLS 63
#endif

float wall_density(float d) {
    if (d >= H) {
        return 0.0;
    }
    float q = max(d / H, 0.0);
    float q2 = q * q;
    float f = q * (1.0 + q2 * (-4.0 / 3.0 + q2 * (6.0 / 5.0 + q2 * (-4.0 / 7.0 + q2 / 9.0))));
    return RHO0 * (315.0 / 256.0) * (128.0 / 315.0 - f);
}

float wall_gradient(float d) {
    float s = 1.0 - clamp(d / H, 0.0, 1.0);
    float s4 = s * s * s * s;
    return (RHO0 / H) * 30.0 * (s4 / 4.0 - s4 * s / 5.0);
}

// the share of the kernel each axis's walls cut off (density) and their net push (gradient),
// the lower wall pushing along +axis and the upper one along -axis
void axis_walls(vec3 p, out vec3 share, out vec3 push) {
    vec3 far = EXTENT - p;
    share = vec3(0.0);
    push = vec3(0.0);
#if (WALLS & 1) != 0
    share.x += wall_density(p.x);
    push.x += wall_gradient(p.x);
#endif
#if (WALLS & 2) != 0
    share.x += wall_density(far.x);
    push.x -= wall_gradient(far.x);
#endif
#if (WALLS & 4) != 0
    share.y += wall_density(p.y);
    push.y += wall_gradient(p.y);
#endif
#if (WALLS & 8) != 0
    share.y += wall_density(far.y);
    push.y -= wall_gradient(far.y);
#endif
#if (WALLS & 16) != 0
    share.z += wall_density(p.z);
    push.z += wall_gradient(p.z);
#endif
#if (WALLS & 32) != 0
    share.z += wall_density(far.z);
    push.z -= wall_gradient(far.z);
#endif
    share /= RHO0;
}

// Where walls meet, their half-spaces overlap; the kernel's share inside the box is taken as
// the product over axes of the share each axis's walls leave, which is exact for a separable
// kernel and counts an edge 3/4 and a corner 7/8 missing instead of 1 and 3/2.
float walls_density(vec3 p) {
#if WALLS == 0
    return 0.0;
#else
    vec3 share, push;
    axis_walls(p, share, push);
    vec3 inside = 1.0 - share;
    return RHO0 * (1.0 - inside.x * inside.y * inside.z);
#endif
}

// sum over walls of |grad rho_wall| times the wall's inward normal, each wall's push scaled by
// the share of its half-space that lies beyond no other wall
vec3 walls_gradient(vec3 p) {
#if WALLS == 0
    return vec3(0.0);
#else
    vec3 share, push;
    axis_walls(p, share, push);
    vec3 inside = 1.0 - share;
    return push * vec3(inside.y * inside.z, inside.x * inside.z, inside.x * inside.y);
#endif
}
