// The domain's six walls as a continuum of fluid mirrored beyond them (pressure mirroring as
// in Akinci et al. 2012, integrated analytically for a planar wall), so a particle next to a
// wall sees the density and the pressure push of the fluid that is missing there.  Without
// this, particles on the floor have half their neighbours, must be compressed twofold to carry
// the column above them, and a resting column collapses.  The closed forms, in q = d / h for a
// particle at distance d from a wall, are derived in fluidbench/kernels.py.
float wall_density(float d) {
    float q = clamp(d / H, 0.0, 1.0);
    float q2 = q * q;
    float f = q * (1.0 + q2 * (-4.0 / 3.0 + q2 * (6.0 / 5.0 + q2 * (-4.0 / 7.0 + q2 / 9.0))));
    return RHO0 * (315.0 / 256.0) * (128.0 / 315.0 - f);
}

float wall_gradient(float d) {
    float s = 1.0 - clamp(d / H, 0.0, 1.0);
    float s4 = s * s * s * s;
    return (RHO0 / H) * 30.0 * (s4 / 4.0 - s4 * s / 5.0);
}

// Where walls meet, their half-spaces overlap; the kernel's share inside the box is taken as
// the product over axes of the share each axis's walls leave, which is exact for a separable
// kernel and counts an edge 3/4 and a corner 7/8 missing instead of 1 and 3/2.
vec3 outside_share(vec3 p) {
    vec3 far = EXTENT - p;
    vec3 f;
    for (int axis = 0; axis < 3; ++axis) {
        f[axis] = (wall_density(p[axis]) + wall_density(far[axis])) / RHO0;
    }
    return f;
}

float walls_density(vec3 p) {
    vec3 inside = 1.0 - outside_share(p);
    return RHO0 * (1.0 - inside.x * inside.y * inside.z);
}

// sum over walls of |grad rho_wall| times the wall's inward normal, each wall's push scaled by
// the share of its half-space that lies beyond no other wall
vec3 walls_gradient(vec3 p) {
    vec3 far = EXTENT - p;
    vec3 inside = 1.0 - outside_share(p);
    vec3 others = vec3(inside.y * inside.z, inside.x * inside.z, inside.x * inside.y);
    vec3 g;
    for (int axis = 0; axis < 3; ++axis) {
        g[axis] = (wall_gradient(p[axis]) - wall_gradient(far[axis])) * others[axis];
    }
    return g;
}
