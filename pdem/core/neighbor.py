"""Verlet pair list with skin, built from a cell list over owned + ghost rows.

A pair (a, b) is listed when |x_a - x_b| < R_a + R_b + skin and at least one of the two rows is
owned, once, in canonical orientation: ``lo`` is the row with the lower particle id. The list
stays valid while no particle has moved more than skin/2 since it was built (then no pair that
was farther than R_a + R_b + skin apart can have come into contact).

Each owned row also gets its adjacency (CSR: ``adj_start``, ``adj_pair``, ``adj_mid``) sorted by
partner id, so that its force is summed in an order that does not depend on how particles are
stored or distributed over ranks: the property behind bit-identical serial and parallel runs.

Contact history outlives the list: before a rebuild, the springs of touching pairs are written
into per-particle tables (partner id, spring) on every owned end; after it, each new pair takes
its spring from an owned end's table. The same tables travel with a particle that migrates.
"""
from __future__ import annotations

import numpy as np
from numba import njit


# The 13 neighbour cells "ahead" of a cell (offsets lexicographically above (0, 0, 0)): with the
# pairs inside the cell itself, each pair of neighbouring cells is visited once (half stencil).
_AHEAD = np.array([(0, 0, 1), (0, 1, -1), (0, 1, 0), (0, 1, 1),
                   (1, -1, -1), (1, -1, 0), (1, -1, 1), (1, 0, -1), (1, 0, 0), (1, 0, 1),
                   (1, 1, -1), (1, 1, 0), (1, 1, 1)], np.int64)


@njit(cache=True)
def build_pair_list(pos, radius, gid, n_owned, skin):
    """Candidate pairs within R_a + R_b + skin, at least one owned, lo = lower id.

    pos (n_local, 3) [m]; radius (n_local,); gid (n_local,) int64.
    Returns (pair_lo, pair_hi) uint32 arrays of local rows (unsigned, so that the kernels'
    array accesses through them need no negative-index check), in cell order.

    Cell list with cells of at least 2 R_max + skin (Allen & Tildesley, Computer Simulation of
    Liquids, 2nd ed. 2017, sec. 5.3): rows are counting-sorted into cells and copied into
    cell-ordered arrays, and each cell is compared with itself and the 13 cells ahead of it, so
    every candidate pair is tested once and the inner loop reads memory in order. The order of
    the list does not change any result (forces are summed in partner-id order).
    """
    n = pos.shape[0]
    if n == 0:
        return np.empty(0, np.uint32), np.empty(0, np.uint32)
    rmax = 0.0
    lo0 = pos[0, 0]
    lo1 = pos[0, 1]
    lo2 = pos[0, 2]
    hi0 = lo0
    hi1 = lo1
    hi2 = lo2
    for a in range(n):
        if radius[a] > rmax:
            rmax = radius[a]
        lo0 = min(lo0, pos[a, 0])
        lo1 = min(lo1, pos[a, 1])
        lo2 = min(lo2, pos[a, 2])
        hi0 = max(hi0, pos[a, 0])
        hi1 = max(hi1, pos[a, 1])
        hi2 = max(hi2, pos[a, 2])
    cell = 2.0 * rmax + skin
    # a grid of at most ~8 cells per row: empty cells cost one check each, and a sparse set
    # spread over a large box (a pour's first spheres) must not allocate a huge grid
    while True:
        nc0 = int((hi0 - lo0) / cell) + 1
        nc1 = int((hi1 - lo1) / cell) + 1
        nc2 = int((hi2 - lo2) / cell) + 1
        if nc0 * nc1 * nc2 <= 8 * n + 4096:
            break
        cell *= 1.25
    ncells = nc0 * nc1 * nc2
    cell_of = np.empty(n, np.int64)
    count = np.zeros(ncells + 1, np.int64)
    for a in range(n):
        c0 = min(int((pos[a, 0] - lo0) / cell), nc0 - 1)
        c1 = min(int((pos[a, 1] - lo1) / cell), nc1 - 1)
        c2 = min(int((pos[a, 2] - lo2) / cell), nc2 - 1)
        c = (c0 * nc1 + c1) * nc2 + c2
        cell_of[a] = c
        count[c + 1] += 1
    for c in range(ncells):
        count[c + 1] += count[c]
    order = np.empty(n, np.int64)
    fill = count[:-1].copy()
    for a in range(n):
        c = cell_of[a]
        order[fill[c]] = a
        fill[c] += 1
    # cell-ordered copies of x, y, z, radius and the owned flag
    sx = np.empty(n)
    sy = np.empty(n)
    sz = np.empty(n)
    sr = np.empty(n)
    sown = np.empty(n, np.bool_)
    for k in range(n):
        a = order[k]
        sx[k] = pos[a, 0]
        sy[k] = pos[a, 1]
        sz[k] = pos[a, 2]
        sr[k] = radius[a]
        sown[k] = a < n_owned

    cap = 8 * n + 16
    out_lo = np.empty(cap, np.uint32)
    out_hi = np.empty(cap, np.uint32)
    m = 0
    for c0 in range(nc0):
        for c1 in range(nc1):
            for c2 in range(nc2):
                c = (c0 * nc1 + c1) * nc2 + c2
                first = count[c]
                last = count[c + 1]
                if first == last:
                    continue
                for s in range(-1, 13):
                    if s < 0:
                        e = c
                    else:
                        e0 = c0 + _AHEAD[s, 0]
                        e1 = c1 + _AHEAD[s, 1]
                        e2 = c2 + _AHEAD[s, 2]
                        if e0 >= nc0 or e1 < 0 or e1 >= nc1 or e2 < 0 or e2 >= nc2:
                            continue
                        e = (e0 * nc1 + e1) * nc2 + e2
                    e_last = count[e + 1]
                    for ka in range(first, last):
                        xa = sx[ka]
                        ya = sy[ka]
                        za = sz[ka]
                        ra = sr[ka]
                        owned_a = sown[ka]
                        # within the cell itself, only the rows after ka
                        kb0 = ka + 1 if s < 0 else count[e]
                        for kb in range(kb0, e_last):
                            dx = xa - sx[kb]
                            dy = ya - sy[kb]
                            dz = za - sz[kb]
                            reach = ra + sr[kb] + skin
                            if dx * dx + dy * dy + dz * dz < reach * reach:
                                if not (owned_a or sown[kb]):
                                    continue
                                if m == cap:
                                    cap *= 2
                                    t_lo = np.empty(cap, np.uint32)
                                    t_hi = np.empty(cap, np.uint32)
                                    # element copies: a slice assignment compiles Numba's
                                    # shape-mismatch message formatting (seconds of compile)
                                    for k2 in range(m):
                                        t_lo[k2] = out_lo[k2]
                                        t_hi[k2] = out_hi[k2]
                                    out_lo = t_lo
                                    out_hi = t_hi
                                a = order[ka]
                                b = order[kb]
                                if gid[a] < gid[b]:
                                    out_lo[m] = a
                                    out_hi[m] = b
                                else:
                                    out_lo[m] = b
                                    out_hi[m] = a
                                m += 1
    return out_lo[:m].copy(), out_hi[:m].copy()


@njit(cache=True)
def build_adjacency(pair_lo, pair_hi, gid, n_owned):
    """Per owned row, its pairs sorted by partner id (CSR).

    Returns adj_start (n_owned + 1,) int64, adj_pair (entries,) uint32 pair index and adj_mid
    (n_owned,) int64. Row i's entries are adj_start[i] .. adj_start[i + 1]; those before
    adj_mid[i] have partners with lower ids (row i is the pair's hi end: the stored pair force
    acts on it with a minus sign), those from adj_mid[i] on have higher ids (row i is the lo
    end). Sorting by partner id puts every hi-end entry first, so two plain loops replace a sign
    per entry and give the same sums bit for bit (x + (-1) y == x - y in IEEE arithmetic).
    """
    n_pairs = pair_lo.shape[0]
    start = np.zeros(n_owned + 1, np.int64)
    n_lower = np.zeros(n_owned, np.int64)
    for p in range(n_pairs):
        if pair_lo[p] < n_owned:
            start[pair_lo[p] + 1] += 1
        if pair_hi[p] < n_owned:
            start[pair_hi[p] + 1] += 1
            n_lower[pair_hi[p]] += 1
    for i in range(n_owned):
        start[i + 1] += start[i]
    total = start[n_owned]
    adj_pair = np.empty(total, np.uint32)
    key = np.empty(total, np.int64)
    fill = start[:-1].copy()
    for p in range(n_pairs):
        a = pair_lo[p]
        b = pair_hi[p]
        if a < n_owned:
            k = fill[a]
            adj_pair[k] = p
            key[k] = gid[b]
            fill[a] += 1
        if b < n_owned:
            k = fill[b]
            adj_pair[k] = p
            key[k] = gid[a]
            fill[b] += 1
    # insertion sort each row by partner id (rows are short)
    for i in range(n_owned):
        for k in range(start[i] + 1, start[i + 1]):
            kk = key[k]
            pp = adj_pair[k]
            j = k - 1
            while j >= start[i] and key[j] > kk:
                key[j + 1] = key[j]
                adj_pair[j + 1] = adj_pair[j]
                j -= 1
            key[j + 1] = kk
            adj_pair[j + 1] = pp
    mid = start[:-1] + n_lower
    return start, adj_pair, mid


@njit(cache=True, inline="always")
def _nonzero(hist, p):
    for c in range(hist.shape[1]):
        if hist[p, c] != 0.0:
            return True
    return False


@njit(cache=True)
def count_history_per_particle(pair_lo, pair_hi, hist, n_owned):
    """Largest number of pairs with a non-zero spring that one owned row takes part in."""
    cnt = np.zeros(n_owned, np.int64)
    for p in range(pair_lo.shape[0]):
        if _nonzero(hist, p):
            if pair_lo[p] < n_owned:
                cnt[pair_lo[p]] += 1
            if pair_hi[p] < n_owned:
                cnt[pair_hi[p]] += 1
    best = 0
    for i in range(n_owned):
        if cnt[i] > best:
            best = cnt[i]
    return best


@njit(cache=True)
def store_history(pair_lo, pair_hi, hist, gid, n_owned, table_partner, table_hist):
    """Write every non-zero pair spring into the tables of its owned ends.

    table_partner (n_owned, K) int64, -1 = empty; table_hist (n_owned, K, H) with H the history
    width. K must be at least ``count_history_per_particle``.
    """
    table_partner[:, :] = -1
    fill = np.zeros(n_owned, np.int64)
    H = hist.shape[1]
    for p in range(pair_lo.shape[0]):
        if not _nonzero(hist, p):
            continue
        a = pair_lo[p]
        b = pair_hi[p]
        if a < n_owned:
            k = fill[a]
            table_partner[a, k] = gid[b]
            for c in range(H):
                table_hist[a, k, c] = hist[p, c]
            fill[a] += 1
        if b < n_owned:
            k = fill[b]
            table_partner[b, k] = gid[a]
            for c in range(H):
                table_hist[b, k, c] = hist[p, c]
            fill[b] += 1


@njit(cache=True)
def restore_history(pair_lo, pair_hi, gid, n_owned, table_partner, table_hist, hist):
    """Give each new pair the spring stored under its partner id by an owned end (else zero)."""
    K = table_partner.shape[1]
    for p in range(pair_lo.shape[0]):
        a = pair_lo[p]
        b = pair_hi[p]
        if a < n_owned:
            row = a
            partner = gid[b]
        else:
            row = b
            partner = gid[a]
        H = hist.shape[1]
        for c in range(H):
            hist[p, c] = 0.0
        for k in range(K):
            if table_partner[row, k] == partner:
                for c in range(H):
                    hist[p, c] = table_hist[row, k, c]
                break


def brute_force_pairs(pos, radius, skin):
    """Reference O(N^2) candidate set {(i, j), i < j} for tests."""
    n = len(radius)
    out = set()
    for i in range(n):
        d = np.linalg.norm(pos[i + 1:] - pos[i], axis=1)
        for k in np.nonzero(d < radius[i] + radius[i + 1:] + skin)[0]:
            out.add((i, i + 1 + int(k)))
    return out


def locality_order(position: np.ndarray, gid: np.ndarray, origin: np.ndarray,
                   cell: float) -> np.ndarray | None:
    """Row order by cell of a grid of ``cell`` [m] from ``origin`` (x-major), then by id, so
    that neighbours sit close in memory; ``None`` when the rows are in that order already.

    position (n, 3) [m]; gid (n,) int64. Row order changes no result (sums run in partner-id
    order), only memory locality."""
    n = len(gid)
    if n < 2:
        return None
    c = np.floor((position - origin) / cell).astype(np.int64)
    c = np.clip(c, 0, None)
    dims = c.max(axis=0) + 1
    key = (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2]
    order = np.lexsort((gid, key))
    if np.all(order[1:] > order[:-1]):
        return None
    return order
