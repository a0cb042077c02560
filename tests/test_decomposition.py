"""Unit tests of the decomposition package that need no MPI: slab geometry, SelfComm, one-rank decomposition."""

from __future__ import annotations

import ast
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

import decomposition as dc
from decomposition import (
    DecompositionError,
    RowSchema,
    SelfComm,
    SlabDecomposition,
    SlabLayout,
    balanced_cuts,
    imbalance,
    max_ranks,
    uniform_cuts,
)

REPO = pathlib.Path(__file__).resolve().parents[1]
PKG = REPO / "decomposition"


# -- architecture ---------------------------------------------------------------


def _imports(path: pathlib.Path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, node
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module, node


def test_package_never_imports_pdem_and_mpi4py_only_lazily():
    files = sorted(PKG.glob("*.py"))
    assert files
    for f in files:
        tree = ast.parse(f.read_text())
        top_level = {id(n) for n in tree.body}
        for name, node in _imports(f):
            assert name.split(".")[0] != "pdem", f"{f.name} imports {name}"
            if name.split(".")[0] == "mpi4py":
                assert id(node) not in top_level, f"{f.name} imports mpi4py at module level"


def _clean_env(**extra):
    env = {k: v for k, v in os.environ.items() if k not in dc.launch.LAUNCHER_ENV_VARS and not k.startswith(("PMI", "OMPI_", "PMIX", "SLURM", "HYDRA"))}
    env.pop("PDEM_FORCE_MPI", None)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.update(extra)
    return env


def test_import_and_world_comm_without_launcher_do_not_import_mpi4py():
    code = (
        "import sys, decomposition as d; c = d.world_comm(); "
        "print(type(c).__name__, c.size, 'mpi4py' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], env=_clean_env(), capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["SelfComm", "1", "False"]


def test_launcher_mismatch_is_detected():
    """A one-process python that looks Open-MPI-launched (OMPI_COMM_WORLD_SIZE=2) must refuse to run."""
    code = "import decomposition as d; d.world_comm(); print('NO ERROR')"
    out = subprocess.run(
        [sys.executable, "-c", code],
        env=_clean_env(OMPI_COMM_WORLD_SIZE="2", OMPI_COMM_WORLD_RANK="0"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode != 0, out.stdout
    assert "NO ERROR" not in out.stdout
    assert "LauncherMismatchError" in out.stderr
    assert "different MPI" in out.stderr
    assert "separate one-rank job" in out.stderr
    assert "mpiexec" in out.stderr
    assert "mpirun on PATH" in out.stderr


def test_launcher_size_from_environment():
    ls = dc.launcher_size
    assert ls({}) is None
    assert ls({"OMPI_COMM_WORLD_SIZE": "4"}) == 4
    assert ls({"PMI_SIZE": "3", "PMI_RANK": "0"}) == 3
    assert ls({"PMIX_RANK": "0", "OMPI_COMM_WORLD_SIZE": "2"}) == 2
    assert ls({"SLURM_NTASKS": "8"}) is None  # a plain batch script inside an allocation
    assert ls({"SLURM_NTASKS": "8", "PMI_RANK": "0"}) == 8
    assert ls({"PMI_SIZE": "1", "PMI_RANK": "0"}) == 1


# -- slab geometry --------------------------------------------------------------


def test_owner_bounds_widths():
    lay = SlabLayout(2, [0.0, 1.0, 3.0, 4.0])
    assert lay.size == 3 and lay.axis == 2
    x = np.array([-5.0, 0.0, 0.999, 1.0, 2.5, 3.0, 4.0, 10.0])
    assert lay.owner(x).tolist() == [0, 0, 0, 1, 1, 2, 2, 2]
    pts = np.zeros((3, 3))
    pts[:, 2] = [0.5, 1.5, 3.5]
    assert lay.owner(pts).tolist() == [0, 1, 2]
    assert lay.bounds(1) == (1.0, 3.0)
    np.testing.assert_array_equal(lay.widths(), [1.0, 2.0, 1.0])
    with pytest.raises(ValueError):
        SlabLayout(0, [0.0, 1.0, 1.0])
    with pytest.raises(IndexError):
        lay.bounds(3)


def test_uniform_cuts_and_max_ranks():
    c = uniform_cuts(-1.0, 2.0, 3)
    np.testing.assert_allclose(c, [-1, 0, 1, 2])
    assert c[0] == -1.0 and c[-1] == 2.0
    assert max_ranks(0.0, 1.0, 0.25) == 4
    assert max_ranks(0.0, 1.0, 0.3) == 3
    assert max_ranks(0.0, 0.3, 0.1) == 3  # 0.3/0.1 is 2.9999999999999996 in floating point
    assert max_ranks(0.0, 1.0, 5.0) == 1
    for lo, hi, w in [(0.0, 0.3, 0.1), (0.1, 0.7, 0.2), (-3.0, 11.0, 0.7)]:
        n = max_ranks(lo, hi, w)
        lay = SlabLayout.uniform(0, lo, hi, n)
        SlabDecomposition(_FakeComm(n), lay, w)  # must be accepted
        with pytest.raises(DecompositionError):
            SlabDecomposition(_FakeComm(n + 1), SlabLayout.uniform(0, lo, hi, n + 1), w)


class _FakeComm(SelfComm):
    """Only for constructor checks: pretends to have ``size`` ranks."""

    def __init__(self, size):
        self.size = size


def test_balanced_cuts_equal_weight():
    edges = np.linspace(0.0, 1.0, 101)
    w = np.ones(100)
    np.testing.assert_allclose(balanced_cuts(edges, w, 4, 0.1), [0, 0.25, 0.5, 0.75, 1.0])
    # weight only in [0.5, 1): cuts split that half evenly
    w = np.r_[np.zeros(50), np.ones(50)]
    np.testing.assert_allclose(balanced_cuts(edges, w, 2, 0.1), [0, 0.75, 1.0])
    np.testing.assert_allclose(balanced_cuts(edges, np.zeros(100), 4, 0.1), uniform_cuts(0, 1, 4))
    assert balanced_cuts(edges, w, 1, 0.5).tolist() == [0.0, 1.0]


def test_balanced_cuts_respects_min_width_and_is_deterministic():
    rng = np.random.default_rng(3)
    edges = np.linspace(0.0, 10.0, 4097)
    for trial in range(20):
        w = rng.random(4096) ** 8 * (rng.random(4096) < 0.05)
        if trial % 3 == 0:
            w[:] = 0
            w[rng.integers(0, 4096)] = 100.0  # everything in one bin
        size = int(rng.integers(2, 9))
        min_w = float(rng.uniform(0.0, 10.0 / size))
        c = balanced_cuts(edges, w, size, min_w)
        assert c.shape == (size + 1,)
        assert c[0] == 0.0 and c[-1] == 10.0
        assert np.all(np.diff(c) > 0)
        assert np.all(np.diff(c) >= min_w * (1 - 1e-9))
        np.testing.assert_array_equal(c, balanced_cuts(edges, w.copy(), size, min_w))


def test_balanced_cuts_crowded_one_side():
    edges = np.linspace(0.0, 1.0, 1001)
    w = np.zeros(1000)
    w[:10] = 1.0  # all weight in [0, 0.01)
    c = balanced_cuts(edges, w, 4, 0.2)
    np.testing.assert_allclose(c, [0, 0.2, 0.4, 0.6, 1.0])
    c = balanced_cuts(edges, w[::-1], 4, 0.2)
    np.testing.assert_allclose(c, [0, 0.4, 0.6, 0.8, 1.0])
    with pytest.raises(DecompositionError):
        balanced_cuts(edges, w, 6, 0.2)


def test_balanced_cuts_binding_constraint_not_worse_than_projection():
    x = np.random.default_rng(77).uniform(0.02, 0.35, size=600)
    wt = np.where(x > 0.2, 5.0, 1.0)
    edges = np.linspace(0, 1, 4097)
    h = np.bincount(np.clip((x * 4096).astype(int), 0, 4095), weights=wt, minlength=4096)
    c = balanced_cuts(edges, h, 4, 0.08)
    assert np.all(np.diff(c) >= 0.08 * (1 - 1e-9))
    loads = np.bincount(SlabLayout(0, c).owner(x), weights=wt, minlength=4)
    assert loads.max() < 700  # the plain equal-weight projection gives 775


def test_imbalance():
    assert imbalance([0, 0, 0]) == 1.0
    assert imbalance([]) == 1.0
    assert imbalance([5, 5]) == 1.0
    assert imbalance([3, 1]) == 1.5
    assert imbalance([4, 0, 0, 0]) == 4.0


# -- SelfComm -------------------------------------------------------------------


def test_selfcomm_semantics():
    c = SelfComm()
    assert (c.rank, c.size) == (0, 1)
    for op in ("sum", "max", "min"):
        assert c.allreduce(3.5, op) == 3.5
    with pytest.raises(ValueError):
        c.allreduce(1, "prod")
    a = np.arange(4.0)
    r = c.allreduce_array(a, "max")
    assert r is not a and np.array_equal(r, a)
    assert c.allgather({"a": 1}) == [{"a": 1}]
    assert c.gather(7) == [7]
    assert c.bcast("x") == "x"
    c.barrier()
    assert c.maxloc(2.0, "p") == (2.0, "p")
    with pytest.raises(SystemExit) as e:
        c.abort(3)
    assert e.value.code == 3
    assert c.exchange({}, np.float64, (3,)) == {}
    got = c.exchange({0: np.ones((2, 3))}, np.float64, (3,))
    assert got[0].shape == (2, 3) and np.all(got[0] == 1)
    dst = {0: np.zeros(4)}
    c.exchange_into({0: np.arange(4.0)}, dst)
    assert dst[0].tolist() == [0, 1, 2, 3]
    src = {0: np.arange(4.0)}
    prepared = c.persistent_exchange(src, dst)
    src[0][...] = 7.0
    prepared.run()
    assert dst[0].tolist() == [7, 7, 7, 7]
    prepared.close()
    with pytest.raises(RuntimeError, match="closed"):
        prepared.run()
    out = np.zeros(2)
    c.allreduce_into(np.array([1.5, -2.0]), out, "max")
    assert out.tolist() == [1.5, -2.0]
    with pytest.raises(ValueError, match="unknown reduction op"):
        c.allreduce_into(np.array([1.5, -2.0]), out, "prod")
    buf, counts = c.alltoallv(np.arange(5, dtype=np.uint8), [5])
    assert buf.tolist() == [0, 1, 2, 3, 4] and counts.tolist() == [5]
    assert isinstance(dc.world_comm(), SelfComm) or dc.world_comm().size > 1


# -- packing --------------------------------------------------------------------


def test_row_schema_roundtrip_mixed_dtypes():
    n = 7
    arrays = {
        "x": np.random.default_rng(0).random((n, 3)),
        "id": np.arange(n, dtype=np.int64),
        "k": np.arange(n * 4 * 3, dtype=np.float32).reshape(n, 4, 3),
        "b": np.arange(n) % 2 == 0,
        "i8": np.arange(n, dtype=np.int8),
    }
    s = RowSchema.from_arrays(arrays)
    rows = np.array([5, 0, 3])
    buf = s.pack(arrays, rows)
    assert buf.dtype == np.uint8 and buf.nbytes == s.nbytes(3)
    m, views = s.unpack(buf)
    assert m == 3
    for (name, a), v in zip(arrays.items(), views):
        np.testing.assert_array_equal(v, a[rows])
        assert v.dtype == a.dtype
    m, views = s.unpack(s.pack(arrays, np.zeros(0, np.int64)))
    assert m == 0 and views[2].shape == (0, 4, 3)
    with pytest.raises(TypeError):
        RowSchema.from_arrays({"o": np.empty(3, dtype=object)})
    with pytest.raises(ValueError):
        RowSchema.from_arrays({"a": np.zeros(3), "b": np.zeros(4)})


# -- one-rank decomposition -----------------------------------------------------


def _rows(n, seed=0):
    rng = np.random.default_rng(seed)
    return {
        "x": rng.uniform(0, 1, (n, 3)),
        "id": np.arange(n, dtype=np.int64),
        "kk": rng.random((n, 2, 3)).astype(np.float32),
    }


def test_one_rank_decomposition_identity():
    dec = SlabDecomposition(SelfComm(), SlabLayout.uniform(1, 0.0, 1.0, 1), 0.1)
    assert dec.neighbours == []
    rows = _rows(50)
    rows["x"][0, 1] = -3.0  # out of range: still owned by the end rank
    out = dec.migrate(rows, "x", "id")
    for k in rows:
        np.testing.assert_array_equal(out[k], rows[k])
    out2 = dec.migrate(rows, "x", "id", global_exchange=True)
    np.testing.assert_array_equal(out2["id"], rows["id"])
    g = dec.build_ghosts(out, "x", ["x", "id", "kk"])
    assert g["x"].shape == (0, 3) and g["kk"].shape == (0, 2, 3) and g["id"].dtype == np.int64
    assert dec.n_ghost == 0
    dec.refresh_ghosts(out, ["kk"], g)
    assert dec.counts().tolist() == [50]
    assert dec.rebalance(out["x"], None, 1.1) is False


def test_one_rank_decomposition_checks():
    with pytest.raises(DecompositionError, match="at most 3"):
        SlabDecomposition(_FakeComm(4), SlabLayout.uniform(0, 0.0, 1.0, 4), 0.3)
    with pytest.raises(DecompositionError, match="communicator has 1"):
        SlabDecomposition(SelfComm(), SlabLayout.uniform(0, 0.0, 1.0, 2), 0.1)
    dec = SlabDecomposition(SelfComm(), SlabLayout.uniform(0, 0.0, 1.0, 1), 0.1)
    with pytest.raises(RuntimeError):
        dec.refresh_ghosts(_rows(3), ["x"], {"x": np.zeros((0, 3))})
    rows = _rows(5)
    g = dec.build_ghosts(rows, "x", ["x"])
    with pytest.raises(KeyError):
        dec.refresh_ghosts(rows, ["kk"], g)  # not a build field
    with pytest.raises(ValueError):
        dec.refresh_ghosts(_rows(6), ["x"], g)  # owned rows changed since build
