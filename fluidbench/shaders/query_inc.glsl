// The neighbourhood query (report section 2.1.1) over the sorted particles.
// Needs: uniform highp isampler2D u_cell_start (cell_start[key], one entry per key plus one).
//
// corner8: the 2x2x2 cells around the cell corner nearest to p; sees all of h only when
//          h <= cell / 2.  cell27: the 3x3x3 cells around p's own cell; h <= cell.
void query_range(vec3 p, out ivec3 lo, out ivec3 hi) {
#if QUERY_CELL27
    ivec3 c = cell_of(p);
    lo = max(c - 1, ivec3(0));
    hi = min(c + 1, CELLS - 1);
#else
    ivec3 corner = ivec3(floor(p / CELL_SIZE + 0.5));
    lo = max(corner - 1, ivec3(0));
    hi = min(corner, CELLS - 1);
#endif
}

int cell_start_of(int key) {
#if defined COMPUTE_SHADER
    return u_cell_start[key];
#else
    return texelFetch(u_cell_start, texel(key), 0).r;
#endif
}

// The sorted-particle span of the cells (x .. x_end, y, z): returns its first index and sets
// its end and the next x to visit.  With linear keys the cells of a row are contiguous, so one
// span covers the whole row; Z-order keys give one cell a span.
int span_begin(int x, int x_end, int y, int z, out int end, out int next_x) {
#if KEY_MORTON
    int key = cell_key(ivec3(x, y, z));
    end = cell_start_of(key + 1);
    next_x = x + 1;
    return cell_start_of(key);
#else
    end = cell_start_of(cell_key(ivec3(x_end, y, z)) + 1);
    next_x = x_end + 1;
    return cell_start_of(cell_key(ivec3(x, y, z)));
#endif
}

// FOR_EACH_CANDIDATE(p, j) { ... } runs its body for every sorted index j in the cells the
// query returns for point p.  A macro because GLSL has no closures; one line because GLSL ES
// has no line continuation; its own variables start with q_.
#define FOR_EACH_CANDIDATE(P, J) ivec3 q_lo; ivec3 q_hi; query_range(P, q_lo, q_hi); for (int q_z = q_lo.z; q_z <= q_hi.z; ++q_z) for (int q_y = q_lo.y; q_y <= q_hi.y; ++q_y) for (int q_x = q_lo.x, q_next = 0, q_end = 0; q_x <= q_hi.x; q_x = q_next) for (int J = span_begin(q_x, q_hi.x, q_y, q_z, q_end, q_next); J < q_end; ++J)

// A neighbour list holds, for one particle i, the particles j != i within h in the order the
// query visits them: at most NEAR_CAP of them, and how many there are.  NEAR is the force
// pass's test of a pair, so that a list holds exactly the pairs whose terms it adds.
#define NEAR(R2) ((R2) < H * H && (R2) > 0.0)
