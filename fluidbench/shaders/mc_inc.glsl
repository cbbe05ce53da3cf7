// Marching cubes over S^3 node-centred samples (report section 2.4), shared by every form.
// Needs: u_field (phi, grad phi) per sample, or with PHI_ONLY defined phi alone (an R32F
// texture, a quarter of the bytes: the input VTK's Flying Edges takes), u_triangles (the 256 x 16 case table as an integer
// texture: GLES uniform arrays are too small for it), u_samples, u_iso, u_spacing; with u_closed
// set, u_outside (a value below the iso value: "no fluid").  A compute shader reads the case
// table from a storage buffer instead (the 16th int of a case is its triangle count): on llvmpipe a buffer load of one int costs less than a texel fetch.  The field stays
// a texture there too: a texel fetch reads a vec4 sample in one gather, a buffer load in four.
#pragma input vec4 u_field texture     // (phi, grad phi) per sample, or phi alone
#pragma input int u_triangles vertex   // the case table, 16 x 256
#pragma input int case_table compute   // the same, 16 ints a case (the 16th its count)
#if defined COMPUTE_SHADER
#define TRIANGLE_EDGE(cube, slot) case_table[16 * (cube) + (slot)]
#else
#define TRIANGLE_EDGE(cube, slot) texelFetch(u_triangles, ivec2(slot, cube), 0).r
#endif
uniform int u_samples;
uniform float u_iso;
uniform vec3 u_spacing;
uniform bool u_closed;
uniform float u_outside;

const ivec3 MC_CORNER[8] = ivec3[8](ivec3(0, 0, 0), ivec3(1, 0, 0), ivec3(1, 1, 0), ivec3(0, 1, 0),
                                    ivec3(0, 0, 1), ivec3(1, 0, 1), ivec3(1, 1, 1), ivec3(0, 1, 1));
// edge e runs from its lower corner MC_EDGE_ORIGIN[e] one step along axis MC_EDGE_AXIS[e]
const ivec3 MC_EDGE_ORIGIN[12] = ivec3[12](
    ivec3(0, 0, 0), ivec3(1, 0, 0), ivec3(0, 1, 0), ivec3(0, 0, 0),
    ivec3(0, 0, 1), ivec3(1, 0, 1), ivec3(0, 1, 1), ivec3(0, 0, 1),
    ivec3(0, 0, 0), ivec3(1, 0, 0), ivec3(1, 1, 0), ivec3(0, 1, 0));
const int MC_EDGE_AXIS[12] = int[12](0, 1, 0, 1, 0, 1, 0, 1, 2, 2, 2, 2);

int node_index(ivec3 n) {
    return n.x + u_samples * (n.y + u_samples * n.z);
}

float phi_at(ivec3 n) {
    return texelFetch(u_field, texel(node_index(n)), 0).x;
}

#ifndef PHI_ONLY
#define PHI_ONLY 0
#endif
#if PHI_ONLY
// grad phi by central differences of the samples, one-sided on the grid's boundary
// (numpy.gradient's, and fluidbench.stages.field.from_volume's)
vec4 sample_at(ivec3 n) {
    ivec3 lo = max(n - 1, ivec3(0));
    ivec3 hi = min(n + 1, ivec3(u_samples - 1));
    vec3 g = vec3(phi_at(ivec3(hi.x, n.y, n.z)) - phi_at(ivec3(lo.x, n.y, n.z)),
                  phi_at(ivec3(n.x, hi.y, n.z)) - phi_at(ivec3(n.x, lo.y, n.z)),
                  phi_at(ivec3(n.x, n.y, hi.z)) - phi_at(ivec3(n.x, n.y, lo.z)));
    return vec4(phi_at(n), g / (vec3(hi - lo) * u_spacing));
}
#else
vec4 sample_at(ivec3 n) {
    return texelFetch(u_field, texel(node_index(n)), 0);
}
#endif

// phi as the forms read it (see field_at)
float field_phi(ivec3 n) {
    float phi = phi_at(n);
    if (u_closed && (any(equal(n, ivec3(0))) || any(equal(n, ivec3(u_samples - 1))))) {
        phi = min(phi, u_outside);
    }
    return phi;
}

vec4 field_at(ivec3 n) {
    vec4 f = sample_at(n);
    if (u_closed) {
        // Fluid resting on a wall would leave the surface open there: samples on the domain's
        // boundary read as empty, their gradient pointing into the domain, which closes the
        // surface just inside the walls.
        vec3 inward = vec3(equal(n, ivec3(0))) - vec3(equal(n, ivec3(u_samples - 1)));
        if (inward != vec3(0.0)) {
            f = vec4(min(f.x, u_outside), inward / u_spacing);
        }
    }
    return f;
}

ivec3 cell_coords(int cell) {
    int c = u_samples - 1;
    return ivec3(cell % c, (cell / c) % c, cell / (c * c));
}

// Bit c is set when corner c is higher than the iso value (inside the fluid).
int cube_index(ivec3 cell) {
    int cube = 0;
    for (int c = 0; c < 8; ++c) {
        if (field_phi(cell + MC_CORNER[c]) > u_iso) {
            cube |= 1 << c;
        }
    }
    return cube;
}

int triangle_edge(int cube, int slot) {
    return TRIANGLE_EDGE(cube, slot);
}

// The vertex on the grid edge from node n0 one step along axis, interpolated at the iso value.
// It is always computed from the edge's lower node to its upper one, so the cells sharing an
// edge produce identical bits; edge_id = 3 * n0 + axis names it for welding and comparison.
void axis_vertex(ivec3 n0, int axis, out vec3 position, out vec3 normal, out int edge_id) {
    ivec3 unit = ivec3(equal(ivec3(axis), ivec3(0, 1, 2)));
    vec4 a = field_at(n0);
    vec4 b = field_at(n0 + unit);
    float t = (u_iso - a.x) / (b.x - a.x);
    position = (vec3(n0) + t * vec3(unit)) * u_spacing;
    vec3 g = mix(a.yzw, b.yzw, t);
    float len = length(g);
    // the normal points down the gradient: out of the fluid
    normal = len > 0.0 ? -g / len : vec3(0.0);
    edge_id = 3 * node_index(n0) + axis;
}

// the vertex on edge e of a cell
void edge_vertex(ivec3 cell, int e, out vec3 position, out vec3 normal, out int edge_id) {
    axis_vertex(cell + MC_EDGE_ORIGIN[e], MC_EDGE_AXIS[e], position, normal, edge_id);
}
