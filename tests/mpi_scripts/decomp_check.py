"""MPI check script for the decomposition package; run under mpiexec with N ranks.

Usage: mpiexec -n N python tests/mpi_scripts/decomp_check.py MODE
MODE: stress | far | toomany | comm.  Prints "ALL OK ..." on rank 0 when the checks pass;
any failed assertion aborts the whole job with a non-zero exit code.
"""

from __future__ import annotations

import os
import sys
import traceback

import numpy as np

sys.path.insert(0, os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..")))

from decomposition import (  # noqa: E402
    DecompositionError,
    MigrationError,
    MpiComm,
    SlabDecomposition,
    SlabLayout,
    imbalance,
    world_comm,
)

NTOT = 600
K = 4
GW = 0.08


def v_of(ids, step):
    """Velocity payload as a function of id and step, shape (n, 3)."""
    return np.stack([ids * 1.0 + step, ids * 2.0 - step, np.full(ids.shape, float(step))], axis=1)


def kk_of(ids):
    """(n, K, 3) float32 payload as a function of id."""
    return (ids[:, None, None] * 0.25 + np.arange(K * 3, dtype=np.float64).reshape(1, K, 3)).astype(np.float32)


def reflect(x):
    """Reflect coordinates into [0, 1]."""
    x = np.where(x < 0.0, -x, x)
    return np.where(x > 1.0, 2.0 - x, x)


class Checker:
    def __init__(self, comm, dec):
        self.comm = comm
        self.dec = dec
        self.rank = comm.rank
        self.size = comm.size

    def check_owned(self, owned, truth_x, step):
        """Every id owned exactly once, in the right slab, with intact payload."""
        dec = self.dec
        ids = owned["id"]
        gathered = self.comm.allgather((ids.copy(), owned["x"][:, 0].copy()))
        all_ids = np.concatenate([g[0] for g in gathered])
        assert all_ids.size == NTOT, f"lost/duplicated rows: {all_ids.size} != {NTOT}"
        assert np.array_equal(np.sort(all_ids), np.arange(NTOT)), "ids not owned exactly once"
        assert np.array_equal(dec.layout.owner(owned["x"]), np.full(ids.size, self.rank)), "row in wrong slab"
        assert np.array_equal(owned["x"], truth_x[ids]), "positions corrupted"
        assert np.array_equal(owned["v"], v_of(ids, step)), "v payload corrupted"
        assert np.array_equal(owned["kk"], kk_of(ids)), "(n,K,3) payload corrupted"
        assert owned["kk"].dtype == np.float32 and owned["kk"].shape == (ids.size, K, 3)
        assert np.array_equal(owned["tag"], (ids * 7 + 3).astype(np.int64)), "int64 payload corrupted"
        assert np.array_equal(owned["kind"], (ids % 5).astype(np.int32)), "int32 payload corrupted"
        assert np.array_equal(owned["flag"], ids % 2 == 0), "bool payload corrupted"
        return gathered

    def expected_ghosts(self, gathered):
        """Brute force: ids of neighbour rows within GW of the shared cuts (lower first)."""
        cuts = self.dec.layout.cuts
        r = self.rank
        parts = []
        if r > 0:
            ids_p, x_p = gathered[r - 1]
            parts.append(ids_p[(cuts[r] - x_p) <= GW])
        if r < self.size - 1:
            ids_p, x_p = gathered[r + 1]
            parts.append(ids_p[(x_p - cuts[r + 1]) <= GW])
        return np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)

    def check_ghosts(self, owned, gathered, truth_x, step):
        dec = self.dec
        ghosts = dec.build_ghosts(owned, "x", ["x", "id", "v", "kk"])
        exp = self.expected_ghosts(gathered)
        gid = ghosts["id"]
        assert np.array_equal(gid, exp), f"rank {self.rank}: ghost ids {gid} != expected {exp}"
        assert dec.n_ghost == gid.size
        assert np.array_equal(ghosts["x"], truth_x[gid])
        assert np.array_equal(ghosts["v"], v_of(gid, step))
        assert np.array_equal(ghosts["kk"], kk_of(gid))
        assert set(ghosts) == {"x", "id", "v", "kk"}
        # refresh a subset: only v changes
        kk_orig = owned["kk"].copy()
        owned["v"] += 1000.0
        buf_id = {p: b.__array_interface__["data"][0] for p, b in dec._ghost_plan.send_bufs.items()}
        for rep in range(2):
            owned["v"] += 1.0
            dec.refresh_ghosts(owned, ["v"], ghosts)
            assert np.array_equal(ghosts["v"], v_of(gid, step) + 1001.0 + rep), "refresh(v) wrong"
            assert np.array_equal(ghosts["kk"], kk_of(gid)), "refresh touched a field not asked for"
        # refresh several fields in a different order
        owned["kk"] *= 2
        owned["x"] += 0.0  # unchanged
        dec.refresh_ghosts(owned, ["kk", "v", "x"], ghosts)
        assert np.array_equal(ghosts["kk"], 2 * kk_of(gid)), "refresh(kk) wrong"
        assert np.array_equal(ghosts["v"], v_of(gid, step) + 1002.0)
        assert np.array_equal(ghosts["x"], truth_x[gid])
        # preallocated buffers were reused
        assert buf_id == {p: b.__array_interface__["data"][0] for p, b in dec._ghost_plan.send_bufs.items()}
        # a new array object under the same name: the refresh (which caches what it bound to)
        # must read the new one, and a closed plan must rebind instead of using freed requests
        owned["v"] = owned["v"] + 5.0
        dec.refresh_ghosts(owned, ["v"], ghosts)
        assert np.array_equal(ghosts["v"], v_of(gid, step) + 1007.0), "refresh read a stale array"
        dec.close()
        owned["v"] += 1.0
        dec.refresh_ghosts(owned, ["v"], ghosts)
        assert np.array_equal(ghosts["v"], v_of(gid, step) + 1008.0), "refresh after close() wrong"
        owned["kk"][...] = kk_orig
        owned["v"] = v_of(owned["id"], step)
        return ghosts


def make_rows(ids, x, step):
    return {
        "x": x[ids].copy(),
        "id": ids.astype(np.int64),
        "v": v_of(ids, step),
        "kk": kk_of(ids),
        "tag": (ids * 7 + 3).astype(np.int64),
        "kind": (ids % 5).astype(np.int32),
        "flag": ids % 2 == 0,
    }


def stress(comm):
    size, rank = comm.size, comm.rank
    layout = SlabLayout.uniform(0, 0.0, 1.0, size)
    dec = SlabDecomposition(comm, layout, GW)
    chk = Checker(comm, dec)
    rng = np.random.default_rng(12345)
    truth = rng.uniform(0.0, 1.0, size=(NTOT, 3))
    truth[:, 0] = rng.uniform(0.0, 0.3, size=NTOT)  # crowded: some ranks start empty
    ids_all = np.arange(NTOT)
    owned = make_rows(ids_all[layout.owner(truth) == rank], truth, 0)
    counts0 = dec.counts(owned["id"].size)
    assert counts0.sum() == NTOT and (counts0 == 0).any(), counts0

    crossings = 0

    def step_loop(owned, truth, s0, nsteps):
        nonlocal crossings
        for step in range(s0, s0 + nsteps):
            dmax = 0.9 * float(dec.layout.widths().min())
            disp = np.random.default_rng(1000 + step).uniform(-dmax, dmax, size=NTOT)
            before = dec.layout.owner(truth)
            truth = truth.copy()
            truth[:, 0] = reflect(truth[:, 0] + disp)
            crossings += int(np.count_nonzero(dec.layout.owner(truth) != before))
            x = owned["x"].copy()
            x[:, 0] = reflect(x[:, 0] + disp[owned["id"]])
            owned["x"] = x
            owned["v"] = v_of(owned["id"], step)
            pre = comm.allgather((owned["id"].copy(), dec.layout.owner(owned["x"])))
            owned = dec.migrate(owned, "x", "id")
            # deterministic order: kept rows, then rows from lower ranks, then upper, in sender order
            exp = [pre[rank][0][pre[rank][1] == rank]]
            exp += [pre[p][0][pre[p][1] == rank] for p in range(size) if p != rank]
            assert np.array_equal(owned["id"], np.concatenate(exp)), "migration order not deterministic"
            gathered = chk.check_owned(owned, truth, step)
            chk.check_ghosts(owned, gathered, truth, step)
        return owned, truth

    # step 0 without motion: zero-particle ranks migrate and build ghosts
    owned = dec.migrate(owned, "x", "id")
    gathered = chk.check_owned(owned, truth, 0)
    chk.check_ghosts(owned, gathered, truth, 0)
    owned, truth = step_loop(owned, truth, 1, 8)
    assert crossings > NTOT, f"too few cut crossings ({crossings}) to be a real test"

    # --- rebalance: crowd everything near the lower end -----------------------
    crowd = np.random.default_rng(77).uniform(0.02, 0.35, size=NTOT)
    truth = truth.copy()
    truth[:, 0] = crowd
    x = owned["x"].copy()
    x[:, 0] = crowd[owned["id"]]
    owned["x"] = x
    owned = dec.migrate(owned, "x", "id", global_exchange=True)
    chk.check_owned(owned, truth, 8)
    before = imbalance(dec.counts())
    threshold = 1.15
    if size > 1:
        assert before > threshold, before
    changed = dec.rebalance(owned["x"], None, threshold)
    assert changed == (size > 1)
    all_cuts = comm.allgather(dec.layout.cuts.tobytes())
    assert all(c == all_cuts[0] for c in all_cuts), "ranks disagree on cuts"
    assert (dec.layout.widths() >= GW * (1 - 1e-9)).all(), dec.layout.widths()
    owned = dec.migrate(owned, "x", "id")  # automatically an all-to-all after rebalance
    counts = dec.counts()
    after = imbalance(counts)
    assert after <= threshold, f"imbalance {after} > {threshold}, counts {counts}, cuts {dec.layout.cuts}"
    gathered = chk.check_owned(owned, truth, 8)
    chk.check_ghosts(owned, gathered, truth, 8)
    assert dec.rebalance(owned["x"], None, threshold) is False  # already balanced

    # weighted rebalance: heavy rows (weight 5) on the upper part of the crowd.  The
    # min-width constraint may bind here, so require improvement, not perfection.
    w = np.where(owned["x"][:, 0] > 0.2, 5.0, 1.0)
    w_before = imbalance(dec.loads(owned["x"], w))
    if w_before > threshold:
        if not dec.rebalance(owned["x"], w, threshold):
            w = None
    if w_before > threshold and w is not None:
        owned = dec.migrate(owned, "x", "id")
        w = np.where(owned["x"][:, 0] > 0.2, 5.0, 1.0)
        w_after = imbalance(dec.loads(owned["x"], w))
        assert w_after < w_before, (w_before, w_after, dec.loads(owned["x"], w))
        assert (dec.layout.widths() >= GW * (1 - 1e-9)).all()
        gathered = chk.check_owned(owned, truth, 8)
        chk.check_ghosts(owned, gathered, truth, 8)

    # keep stepping on the rebalanced (non-uniform) layout
    owned, truth = step_loop(owned, truth, 9, 4)
    return f"imbalance {before:.2f} -> {after:.3f}, crossings {crossings}, cuts {np.round(dec.layout.cuts, 4).tolist()}"


def far(comm):
    size, rank = comm.size, comm.rank
    layout = SlabLayout.uniform(0, 0.0, 1.0, size)
    dec = SlabDecomposition(comm, layout, 0.05)
    truth = np.random.default_rng(5).uniform(0.0, 1.0, size=(60, 3))
    ids = np.arange(60)
    mine = ids[layout.owner(truth) == rank]
    rows = {"x": truth[mine].copy(), "id": mine.astype(np.int64)}
    if rank == 0:
        rows["x"][0, 0] = 0.95  # jumps from rank 0 to the last rank
        bad_id = int(rows["id"][0])
    else:
        bad_id = None
    bad_id = comm.bcast(bad_id, 0)
    try:
        dec.migrate(rows, "x", "id")
        line = f"rank {rank} NO ERROR"
    except MigrationError as exc:
        line = f"rank {rank} MigrationError: {exc}"
    _print_gathered(comm, line)
    return f"bad id {bad_id}"


def _print_gathered(comm, line):
    """Print one line per rank, from rank 0 (mpiexec may interleave direct prints)."""
    lines = comm.gather(line.replace("\n", " "), root=0)
    if comm.rank == 0:
        print("\n".join(lines), flush=True)


def toomany(comm):
    layout = SlabLayout.uniform(0, 0.0, 1.0, comm.size)
    try:
        SlabDecomposition(comm, layout, 0.3)
        line = f"rank {comm.rank} NO ERROR"
    except DecompositionError as exc:
        line = f"rank {comm.rank} DecompositionError: {exc}"
    _print_gathered(comm, line)
    return "done"


def comm_api(comm):
    """MpiComm semantics: reductions, gathers, maxloc ties, point-to-point and all-to-all."""
    size, rank = comm.size, comm.rank
    assert comm.allreduce(rank + 1, "sum") == size * (size + 1) // 2
    assert comm.allreduce(rank, "max") == size - 1
    assert comm.allreduce(rank + 0.5, "min") == 0.5
    a = comm.allreduce_array(np.array([rank, -rank, 1.5]), "sum")
    assert a.tolist() == [sum(range(size)), -sum(range(size)), 1.5 * size]
    assert comm.allreduce_array(np.array([rank], dtype=np.int32), "max").tolist() == [size - 1]
    assert comm.allreduce_array(np.array([rank == 1, True]), "min").tolist() == [False, True]
    assert comm.allgather(rank * 10) == [r * 10 for r in range(size)]
    g = comm.gather(("r", rank), root=1)
    assert (g == [("r", r) for r in range(size)]) if rank == 1 else g is None
    assert comm.bcast({"v": rank}, root=size - 1) == {"v": size - 1}
    # maxloc: ties go to the lowest rank
    v = 5.0 if rank >= 1 else 1.0
    assert comm.maxloc(v, f"payload{rank}") == (5.0, "payload1")
    assert comm.maxloc(float(rank), rank * 100) == (float(size - 1), (size - 1) * 100)
    # exchange of unknown sizes with the ring neighbours (symmetric peers)
    peers = sorted({(rank - 1) % size, (rank + 1) % size} - {rank})
    sends = {p: np.full((rank + 1 + p, 2), rank * 10 + p, dtype=np.int64) for p in peers}
    got = comm.exchange(sends, np.int64, (2,))
    for p in peers:
        assert got[p].shape == (p + 1 + rank, 2) and np.all(got[p] == p * 10 + rank), got[p]
    recvs = {p: np.empty((p + 1 + rank, 2), dtype=np.int64) for p in peers}
    comm.exchange_into(sends, recvs)
    for p in peers:
        assert np.all(recvs[p] == p * 10 + rank)
    # the same exchange prepared once and run several times (persistent requests)
    prepared = comm.persistent_exchange(sends, recvs)
    for rep in range(3):
        for p in peers:
            sends[p][...] = rank * 10 + p + 100 * rep
            recvs[p][...] = -1
        prepared.run()
        for p in peers:
            assert np.all(recvs[p] == p * 10 + rank + 100 * rep), (rep, recvs[p])
    prepared.close()
    try:
        prepared.run()
        raise AssertionError("a closed persistent exchange ran")
    except RuntimeError:
        pass
    # allocation-free reduction into a preallocated buffer
    out = np.empty(3)
    comm.allreduce_into(np.array([float(rank), -float(rank), 0.5]), out,
                        "max")
    assert out.tolist() == [size - 1, 0.0, 0.5], out
    # all-to-all: rank r sends (r + d) bytes of value r to rank d
    counts = np.array([rank + d for d in range(size)], dtype=np.int64)
    sendbuf = np.full(int(counts.sum()), rank, dtype=np.uint8)
    recvbuf, rc = comm.alltoallv(sendbuf, counts)
    assert rc.tolist() == [s + rank for s in range(size)]
    assert recvbuf.tolist() == sum(([s] * (s + rank) for s in range(size)), [])
    comm.barrier()
    return "comm api ok"


def main():
    mode = sys.argv[1]
    comm = world_comm()
    n_expected = int(os.environ.get("PMI_SIZE", "1"))
    try:
        assert comm.size == n_expected, (comm.size, n_expected)
        if n_expected > 1:
            assert isinstance(comm, MpiComm), comm
        msg = {"stress": stress, "far": far, "toomany": toomany, "comm": comm_api}[mode](comm)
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
