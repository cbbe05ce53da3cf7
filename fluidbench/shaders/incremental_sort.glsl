// The incremental sort (the report's conclusion): particles stay in the order of the last
// sort, so a pair whose key did not change since then is still in order with every other such
// pair.  MARK flags the pairs whose key changed (flags, then scanned: flags[n] = M moved);
// PLAN, one invocation, sizes the repair: the M moved pairs are sorted by the bitonic network
// over q = max(next power of two >= M, one block) elements, or, when M exceeds u_limit, all n
// pairs are (the full sort, the fallback); it writes the work-group count of every network
// pass (zero beyond q) for indirect dispatch, so nothing is read back.  SPLIT gathers the
// moved pairs into B and the others into A; MERGE puts each pair at its rank in its own list
// plus its rank in the other (a binary search), the merge path of two sorted lists.
// defines: LOCAL_SIZE=256 MERGE=1
#if defined COMPUTE_SHADER
precision highp int;
#include "compute_inc.glsl"
#pragma buffer uvec2 pairs
#pragma buffer uint previous_key  // by slot: the key of the last sort
#pragma buffer uint flags         // moved or not, then scanned
#pragma buffer uvec2 moved
#pragma buffer uvec2 kept
#pragma buffer uvec2 sorted
#pragma buffer uint plan          // INCREMENTAL_PLAN (stages/sort.py): PLAN_* word offsets
#pragma input uvec2 schedule      // (k, pairs per group) of every network pass
uniform int u_count;  // invocations
uniform int u_n;      // particles
uniform int u_limit;  // most moved pairs the repair takes
uniform int u_block;  // the network's smallest sort (its shared-memory block)
uniform int u_passes; // entries of schedule
const uint PAD = 0xffffffffu;

bool before(uvec2 a, uvec2 b) {
    return a.x < b.x || (a.x == b.x && a.y < b.y);
}

// how many of list[0 .. len) come before v (pairs are unique, slots differ)
int rank_in(bool in_moved, int len, uvec2 v) {
    int lo = 0;
    int hi = len;
    while (lo < hi) {
        int mid = (lo + hi) >> 1;
        uvec2 x = in_moved ? moved[mid] : kept[mid];
        if (before(x, v)) {
            lo = mid + 1;
        } else {
            hi = mid;
        }
    }
    return lo;
}

void main() {
    int i = invocation();
    if (i >= u_count) {
        return;
    }
#if defined MARK
    flags[i] = pairs[i].x != previous_key[i] ? 1u : 0u;
    if (i == 0) {
        flags[u_n] = 0u;
    }
#elif defined PLAN
    uint m_moved = flags[u_n];
    bool full = m_moved > uint(u_limit);
    uint m = full ? uint(u_n) : m_moved;
    uint q = uint(u_block);
    while (q < m) {
        q <<= 1;
    }
    plan[PLAN_MOVED] = m_moved;
    plan[PLAN_FULL] = full ? 1u : 0u;
    plan[PLAN_SORTED] = m;
    plan[PLAN_SIZE] = q;
    for (int p = 0; p < u_passes; ++p) {
        uvec2 s = schedule[p];
        plan[PLAN_PASSES + 3 * p] = s.x <= q ? q / s.y : 0u;
        plan[PLAN_PASSES + 3 * p + 1] = 1u;
        plan[PLAN_PASSES + 3 * p + 2] = 1u;
    }
#elif defined SPLIT
    bool full = plan[PLAN_FULL] != 0u;
    int m = int(plan[PLAN_SORTED]);
    int q = int(plan[PLAN_SIZE]);
    if (i < u_n) {
        uvec2 pair = pairs[i];
        int f = int(flags[i]);
        if (full) {
            moved[i] = pair;
        } else if (int(flags[i + 1]) != f) {
            moved[f] = pair;
        } else {
            kept[i - f] = pair;
        }
    }
    if (i >= m && i < q) {
        moved[i] = uvec2(PAD, PAD);
    }
#elif defined MERGE
    if (i >= u_n) {
        sorted[i] = pairs[i];  // the padding above every key stays where it is
        return;
    }
    bool full = plan[PLAN_FULL] != 0u;
    int m = int(plan[PLAN_SORTED]);
    int n_kept = full ? 0 : u_n - m;
    uvec2 v;
    int pos;
    if (i < n_kept) {
        v = kept[i];
        pos = i + rank_in(true, m, v);
    } else {
        int j = i - n_kept;
        v = moved[j];
        pos = j + rank_in(false, n_kept, v);
    }
    sorted[pos] = v;
    previous_key[pos] = v.x;
#else
#error "define MARK, PLAN, SPLIT or MERGE"
#endif
}
#endif
