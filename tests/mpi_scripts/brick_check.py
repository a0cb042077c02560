"""MPI check script for the brick decomposition; run under mpiexec with N ranks.

Usage: mpiexec -n N python tests/mpi_scripts/brick_check.py MODE ARG
MODE ARG: ``stress PXxPYxPZ`` (random motion in every direction: migration, ghost completeness
by brute force, staged refresh, rebalancing), ``far PXxPYxPZ`` (a row jumping two bricks),
``slabs AXIS`` (SlabDecomposition and the brick grid with every rank along AXIS agree row for
row). Prints "ALL OK ..." on rank 0 when the checks pass; any failed assertion aborts the whole
job with a non-zero exit code.
"""

from __future__ import annotations

import os
import sys
import traceback

import numpy as np

sys.path.insert(0, os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..")))

from decomp_check import _print_gathered, kk_of, make_rows, reflect, v_of  # noqa: E402

from decomposition import (  # noqa: E402
    BrickDecomposition,
    BrickLayout,
    MigrationError,
    SlabDecomposition,
    SlabLayout,
    imbalance,
    world_comm,
)

NTOT = 800
GW = 0.07
FIELDS = ["x", "id", "v", "kk"]


def parse_grid(text):
    grid = tuple(int(p) for p in text.split("x"))
    assert len(grid) == 3, text
    return grid


def index_of(layout, ranks):
    """(n, 3) brick indices of ranks."""
    _, py, pz = layout.grid
    return np.stack([ranks // (py * pz), (ranks // pz) % py, ranks % pz], axis=1)


def move(truth, layout, step):
    """Every coordinate moves by up to 0.9 of the narrowest brick along its axis (reflected
    into [0, 1]): rows cross faces, edges and corners."""
    rng = np.random.default_rng(1000 + step)
    out = truth.copy()
    for a in range(3):
        d = 0.9 * float(layout.widths(a).min()) if layout.grid[a] > 1 else 0.2
        out[:, a] = reflect(out[:, a] + rng.uniform(-d, d, size=len(out)))
    return out


class Checker:
    def __init__(self, comm, dec):
        self.comm, self.dec, self.rank = comm, dec, comm.rank
        self.edge_ghosts = 0      # ghosts whose owner differs from this brick along >= 2 axes
        self.corner_ghosts = 0    # ... along 3 axes

    def owned(self, owned, truth, step):
        """Every id owned exactly once, in its own brick, with intact payload; returns the
        gathered (ids, coordinates) of all ranks."""
        ids = owned["id"]
        gathered = self.comm.allgather((ids.copy(), owned["x"].copy()))
        all_ids = np.concatenate([g[0] for g in gathered])
        assert np.array_equal(np.sort(all_ids), np.arange(NTOT)), "ids not owned exactly once"
        assert np.array_equal(self.dec.layout.owner(owned["x"]), np.full(ids.size, self.rank))
        assert np.array_equal(owned["x"], truth[ids]), "positions corrupted"
        assert np.array_equal(owned["v"], v_of(ids, step)), "v payload corrupted"
        assert np.array_equal(owned["kk"], kk_of(ids)), "(n,K,3) payload corrupted"
        assert np.array_equal(owned["tag"], (ids * 7 + 3).astype(np.int64))
        assert np.array_equal(owned["flag"], ids % 2 == 0)
        return gathered

    def expected_ghosts(self, gathered):
        """Brute force: every row of another rank inside this rank's ghost box (its brick grown
        by GW along every cut axis)."""
        layout = self.dec.layout
        ids = np.concatenate([g[0] for g in gathered])
        x = np.concatenate([g[1] for g in gathered])
        owner = np.concatenate([np.full(len(g[0]), r) for r, g in enumerate(gathered)])
        lo, hi = layout.bounds(self.rank)
        inside = owner != self.rank
        for a in layout.cut_axes:
            inside &= (x[:, a] >= lo[a] - GW) & (x[:, a] <= hi[a] + GW)
        return np.sort(ids[inside]), dict(zip(ids[inside], owner[inside]))

    def ghosts(self, owned, gathered, truth, step):
        dec = self.dec
        ghosts = dec.build_ghosts(owned, "x", FIELDS)
        gid = ghosts["id"]
        exp, owner_of = self.expected_ghosts(gathered)
        assert len(np.unique(gid)) == len(gid), f"rank {self.rank}: a ghost arrived twice"
        assert np.array_equal(np.sort(gid), exp), \
            f"rank {self.rank}: ghosts {np.setdiff1d(exp, gid)} missing, {np.setdiff1d(gid, exp)} extra"
        assert dec.n_ghost == gid.size
        assert np.array_equal(ghosts["x"], truth[gid])
        assert np.array_equal(ghosts["v"], v_of(gid, step))
        assert np.array_equal(ghosts["kk"], kk_of(gid))
        if gid.size:
            diff = np.count_nonzero(index_of(dec.layout, np.array([owner_of[i] for i in gid]))
                                    != np.array(dec.layout.index(self.rank)), axis=1)
            self.edge_ghosts += int(np.count_nonzero(diff >= 2))
            self.corner_ghosts += int(np.count_nonzero(diff == 3))
        # refresh: rows forwarded in later stages must carry the values of this refresh
        for rep in range(2):
            owned["v"] = owned["v"] + 1000.0
            dec.refresh_ghosts(owned, ["v"], ghosts)
            assert np.array_equal(ghosts["v"], v_of(gid, step) + 1000.0 * (rep + 1)), "refresh(v)"
            assert np.array_equal(ghosts["kk"], kk_of(gid)), "refresh touched a field not asked for"
        owned["kk"] = owned["kk"] * 2
        dec.refresh_ghosts(owned, ["kk", "x", "v"], ghosts)
        assert np.array_equal(ghosts["kk"], 2 * kk_of(gid)), "refresh(kk) wrong"
        assert np.array_equal(ghosts["x"], truth[gid])
        dec.close()
        owned["v"] += 1.0
        dec.refresh_ghosts(owned, ["v"], ghosts)
        assert np.array_equal(ghosts["v"], v_of(gid, step) + 2001.0), "refresh after close() wrong"
        owned["kk"] = kk_of(owned["id"])
        owned["v"] = v_of(owned["id"], step)
        return ghosts


def stress(comm, grid):
    rank = comm.rank
    layout = BrickLayout.uniform(grid, np.zeros(3), np.ones(3))
    dec = BrickDecomposition(comm, layout, GW)
    chk = Checker(comm, dec)
    truth = np.random.default_rng(12345).uniform(0.0, 1.0, size=(NTOT, 3))
    ids_all = np.arange(NTOT)
    owned = make_rows(ids_all[layout.owner(truth) == rank], truth, 0)
    diagonal = 0

    def loop(owned, truth, s0, nsteps):
        nonlocal diagonal
        for step in range(s0, s0 + nsteps):
            new = move(truth, dec.layout, step)
            before, after = dec.layout.owner(truth), dec.layout.owner(new)
            steps = np.count_nonzero(index_of(dec.layout, before) != index_of(dec.layout, after), axis=1)
            diagonal += int(np.count_nonzero(steps >= 2))
            truth = new
            owned["x"] = truth[owned["id"]]
            owned["v"] = v_of(owned["id"], step)
            pre = comm.allgather((owned["id"].copy(), dec.layout.owner(owned["x"])))
            owned = dec.migrate(owned, "x", "id")
            exp = [pre[rank][0][pre[rank][1] == rank]]
            exp += [pre[p][0][pre[p][1] == rank] for p in range(comm.size) if p != rank]
            assert np.array_equal(owned["id"], np.concatenate(exp)), "migration order"
            gathered = chk.owned(owned, truth, step)
            chk.ghosts(owned, gathered, truth, step)
        return owned, truth

    owned = dec.migrate(owned, "x", "id")
    chk.ghosts(owned, chk.owned(owned, truth, 0), truth, 0)
    owned, truth = loop(owned, truth, 1, 6)

    # rebalance: crowd every cut axis towards one end (independently per axis)
    rng = np.random.default_rng(77)
    crowd = np.stack([rng.uniform(0.02, 0.35, NTOT), rng.uniform(0.6, 0.98, NTOT),
                      rng.uniform(0.0, 1.0, NTOT) ** 3], axis=1)
    truth = np.where(np.array(grid) > 1, crowd, truth)
    owned["x"] = truth[owned["id"]]
    owned = dec.migrate(owned, "x", "id", global_exchange=True)
    chk.owned(owned, truth, 6)
    before = imbalance(dec.counts())
    threshold = 1.15
    assert before > threshold, before
    assert dec.rebalance(owned["x"], None, threshold) is True
    cuts = comm.allgather(b"".join(c.tobytes() for c in dec.layout.cuts))
    assert all(c == cuts[0] for c in cuts), "ranks disagree on cuts"
    for a in dec.layout.cut_axes:
        assert (dec.layout.widths(a) >= GW * (1 - 1e-9)).all(), dec.layout.widths(a)
    owned = dec.migrate(owned, "x", "id")  # an all-to-all after rebalance
    counts = dec.counts()
    after = imbalance(counts)
    assert after < before, (before, after)
    # each axis's layers of bricks carry equal loads (what moving the cuts per axis can do)
    ijk = index_of(dec.layout, np.arange(comm.size))
    for a in dec.layout.cut_axes:
        layers = np.bincount(ijk[:, a], weights=counts, minlength=grid[a])
        assert imbalance(layers) <= 1.05, (a, layers)
    gathered = chk.owned(owned, truth, 6)
    chk.ghosts(owned, gathered, truth, 6)
    owned, truth = loop(owned, truth, 7, 4)

    totals = comm.allreduce_array(np.array([chk.edge_ghosts, chk.corner_ghosts, diagonal]), "sum")
    assert totals[2] > 0, "no row ever moved across an edge or a corner"
    if len(dec.layout.cut_axes) >= 2:
        assert totals[0] > 0, "no ghost crossed an edge"
    if len(dec.layout.cut_axes) == 3:
        assert totals[1] > 0, "no ghost crossed a corner"
    return (f"grid {grid}: imbalance {before:.2f} -> {after:.3f}, edge ghosts {totals[0]}, "
            f"corner ghosts {totals[1]}, diagonal moves {totals[2]}")


def far(comm, grid):
    layout = BrickLayout.uniform(grid, np.zeros(3), np.ones(3))
    dec = BrickDecomposition(comm, layout, 0.05)
    truth = np.random.default_rng(5).uniform(0.0, 1.0, size=(60, 3))
    ids = np.arange(60)
    mine = ids[layout.owner(truth) == comm.rank]
    rows = {"x": truth[mine].copy(), "id": mine.astype(np.int64)}
    bad_id = None
    if comm.rank == 0:
        rows["x"][0] = 0.95  # from the brick at the origin to the far corner
        bad_id = int(rows["id"][0])
    bad_id = comm.bcast(bad_id, 0)
    try:
        dec.migrate(rows, "x", "id")
        line = f"rank {comm.rank} NO ERROR"
    except MigrationError as exc:
        line = f"rank {comm.rank} MigrationError: {exc}"
    _print_gathered(comm, line)
    return f"bad id {bad_id}"


def slabs(comm, axis):
    """SlabDecomposition along ``axis`` and the brick grid with every rank along it: the same
    owned rows in the same order, the same ghosts in the same order, the same new cuts."""
    size, rank = comm.size, comm.rank
    slab = SlabDecomposition(comm, SlabLayout.uniform(axis, 0.0, 1.0, size), GW)
    grid = tuple(size if a == axis else 1 for a in range(3))
    brick = BrickDecomposition(comm, BrickLayout.uniform(grid, np.zeros(3), np.ones(3)), GW)
    truth = np.random.default_rng(3).uniform(0.0, 1.0, size=(NTOT, 3))
    truth[:, axis] = np.random.default_rng(4).uniform(0.0, 0.4, NTOT)  # crowded
    ids = np.arange(NTOT)
    a_rows = make_rows(ids[slab.layout.owner(truth) == rank], truth, 0)
    b_rows = make_rows(ids[brick.layout.owner(truth) == rank], truth, 0)

    def same(p, q, what):
        assert p.keys() == q.keys(), what
        for k in p:
            assert np.array_equal(p[k], q[k]), f"{what}: {k} differs"

    same(a_rows, b_rows, "initial rows")
    for step in range(1, 6):
        d = 0.9 * float(slab.layout.widths().min())
        disp = np.random.default_rng(50 + step).uniform(-d, d, NTOT)
        truth = truth.copy()
        truth[:, axis] = reflect(truth[:, axis] + disp)
        if step == 3:
            changed = slab.rebalance(a_rows["x"], None, 1.1)
            assert changed == brick.rebalance(b_rows["x"], None, 1.1) and changed == (size > 1)
            assert np.array_equal(slab.layout.cuts, brick.layout.cuts[axis]), "cuts differ"
        a_rows["x"], b_rows["x"] = truth[a_rows["id"]], truth[b_rows["id"]]
        a_rows = slab.migrate(a_rows, "x", "id")
        b_rows = brick.migrate(b_rows, "x", "id")
        same(a_rows, b_rows, f"step {step} owned rows")
        ga = slab.build_ghosts(a_rows, "x", FIELDS)
        gb = brick.build_ghosts(b_rows, "x", FIELDS)
        same(ga, gb, f"step {step} ghosts")
        a_rows["v"] = a_rows["v"] + step
        b_rows["v"] = b_rows["v"] + step
        slab.refresh_ghosts(a_rows, ["v"], ga)
        brick.refresh_ghosts(b_rows, ["v"], gb)
        same(ga, gb, f"step {step} refreshed ghosts")
    assert slab.neighbours == brick.neighbours
    return f"axis {axis}: cuts {np.round(slab.layout.cuts, 4).tolist()}"


def main():
    mode, arg = sys.argv[1], sys.argv[2]
    comm = world_comm()
    try:
        assert comm.size == int(os.environ.get("PMI_SIZE", "1")), comm.size
        if mode == "slabs":
            msg = slabs(comm, int(arg))
        else:
            msg = {"stress": stress, "far": far}[mode](comm, parse_grid(arg))
    except BaseException:
        sys.stdout.flush()
        sys.stderr.write(f"rank {comm.rank} FAILED:\n{traceback.format_exc()}")
        sys.stderr.flush()
        comm.abort(1)
        raise
    comm.barrier()
    if comm.rank == 0:
        print(f"ALL OK mode={mode} size={comm.size}: {msg}", flush=True)


if __name__ == "__main__":
    main()
