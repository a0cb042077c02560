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


@njit(cache=True)
def build_pair_list(pos, radius, gid, n_owned, skin):
    """Candidate pairs within R_a + R_b + skin, at least one owned, lo = lower id.

    pos (n_local, 3) [m]; radius (n_local,); gid (n_local,) int64.
    Returns (pair_lo, pair_hi) uint32 arrays of local rows (unsigned, so that the kernels'
    array accesses through them need no negative-index check).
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
    # keep the grid no larger than a few cells per particle (sparse or spread-out sets)
    while True:
        nc0 = int((hi0 - lo0) / cell) + 1
        nc1 = int((hi1 - lo1) / cell) + 1
        nc2 = int((hi2 - lo2) / cell) + 1
        if nc0 * nc1 * nc2 <= 4 * n + 64:
            break
        cell *= 1.5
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

    cap = 8 * n + 16
    out_lo = np.empty(cap, np.uint32)
    out_hi = np.empty(cap, np.uint32)
    m = 0
    for a in range(n):
        c = cell_of[a]
        c2 = c % nc2
        c1 = (c // nc2) % nc1
        c0 = c // (nc1 * nc2)
        a_owned = a < n_owned
        for d0 in range(-1, 2):
            e0 = c0 + d0
            if e0 < 0 or e0 >= nc0:
                continue
            for d1 in range(-1, 2):
                e1 = c1 + d1
                if e1 < 0 or e1 >= nc1:
                    continue
                for d2 in range(-1, 2):
                    e2 = c2 + d2
                    if e2 < 0 or e2 >= nc2:
                        continue
                    e = (e0 * nc1 + e1) * nc2 + e2
                    for k in range(count[e], count[e + 1]):
                        b = order[k]
                        if b <= a:
                            continue
                        if not a_owned and b >= n_owned:
                            continue
                        dx = pos[a, 0] - pos[b, 0]
                        dy = pos[a, 1] - pos[b, 1]
                        dz = pos[a, 2] - pos[b, 2]
                        reach = radius[a] + radius[b] + skin
                        if dx * dx + dy * dy + dz * dz < reach * reach:
                            if m == cap:
                                cap *= 2
                                t_lo = np.empty(cap, np.uint32)
                                t_hi = np.empty(cap, np.uint32)
                                # element copies, not a slice assignment: that would compile
                                # Numba's shape-mismatch error message (string formatting), most
                                # of this kernel's compile time
                                for k2 in range(m):
                                    t_lo[k2] = out_lo[k2]
                                    t_hi[k2] = out_hi[k2]
                                out_lo = t_lo
                                out_hi = t_hi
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
