// The SPH kernels of [sph] kernel (KERNEL_WENDLAND), as the density and force passes use them.
//
// density_shape(q2), q2 = r^2 / h^2 < 1: the density kernel without its constant, DENSITY_COEF
// (poly6: (1 - q^2)^3, Mueller et al. 2003; Wendland C2: (1 - q)^4 (1 + 4 q)).
// gradient_shape(r), 0 < r < h: grad W(d) = -GRAD_COEF gradient_shape(r) d for d = x_i - x_j
// (spiky: (1 - q)^2 / r; Wendland C2: (1 - q)^3 / h, the density kernel's own gradient).
// DENSITY_NORM and GRADIENT_NORM are 1, or the lattice normalisation (kernels.normalization).
#ifndef KERNEL_WENDLAND
#define KERNEL_WENDLAND 0
#endif
#if KERNEL_WENDLAND
#define DENSITY_COEF (WENDLAND_COEF * DENSITY_NORM)
#define GRAD_COEF (WENDLAND_GRAD_COEF * GRADIENT_NORM)
float density_shape(float q2) {
    float q = sqrt(q2);
    float s = 1.0 - q;
    float s2 = s * s;
    return s2 * s2 * (1.0 + 4.0 * q);
}
float gradient_shape(float r) {
    float s = 1.0 - r / H;
    return s * s * s * (1.0 / H);
}
#else
#define DENSITY_COEF (POLY6_COEF * DENSITY_NORM)
#define GRAD_COEF (SPIKY_COEF * GRADIENT_NORM)
float density_shape(float q2) {
    float w = 1.0 - q2;
    return w * w * w;
}
float gradient_shape(float r) {
    float s = 1.0 - r / H;
    return s * s / r;
}
#endif
