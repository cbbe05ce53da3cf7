// Counting sort of (cell key, slot) pairs, as GPU fluid codes bin particles: COUNT takes each
// pair's rank in its cell with an atomic add on the cell's counter; an exclusive scan of the
// counters (scan.glsl) gives cell_start; SCATTER puts each pair at cell_start + rank.  Atomic
// ranks come in no particular order, so STABILISE re-ranks each pair by slot within its cell
// (a cell holds a few dozen particles): the result is exactly the (key, slot) order of the
// bitonic sort, and the two sorts are interchangeable.
// defines: LOCAL_SIZE=256 COUNT=1
#if defined COMPUTE_SHADER
precision highp int;
#include "compute_inc.glsl"
#pragma buffer uvec2 pairs
#pragma buffer uint cell_start  // counts, then (scanned) the index
#pragma buffer uint rank
#pragma buffer uvec2 sorted
uniform int u_count;
void main() {
    int i = invocation();
    if (i >= u_count) {
        return;
    }
#if defined COUNT
    rank[i] = atomicAdd(cell_start[pairs[i].x], 1u);
#elif defined SCATTER
    uvec2 pair = pairs[i];
    sorted[cell_start[pair.x] + rank[i]] = pair;
#elif defined STABILISE
    // here ``pairs`` is the scattered order and ``sorted`` the final one
    uvec2 pair = pairs[i];
    uint begin = cell_start[pair.x];
    uint end = cell_start[pair.x + 1u];
    uint before = 0u;
    for (uint p = begin; p < end; ++p) {
        before += pairs[p].y < pair.y ? 1u : 0u;
    }
    sorted[begin + before] = pair;
#else
#error "define COUNT, SCATTER or STABILISE"
#endif
}
#endif
