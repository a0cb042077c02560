"""Checkpoint and restart: a run of N steps equals K steps + restart for N - K, bit for bit.

Real runs of tests/scenes/dense_box.toml (420 frictional spheres thrown across a walled box with a
baffle: contacts with tangential springs, wall springs, rebuilds, load balancing) through
``python -m pdem run`` and ``mpiexec`` from the mpich wheel. Compared: every particle and
contact-history dataset of checkpoint.h5, every frame in particles.h5 and the VTU series, and the
diagnostics log. Also: damaged, foreign and mismatched checkpoints are refused with exit 2 and a
one-line message; SIGTERM/SIGINT stop a run with a checkpoint it continues from identically; a
run killed outright continues from its last periodic checkpoint.
"""
from __future__ import annotations

import csv
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from pdem.io import CheckpointError, read_checkpoint, read_pvd
from pdem.io.checkpoint import LAYOUT_VERSION
from pdem.engine.state import saved_cuts

HERE = Path(__file__).parent
BASE_SCENE = HERE / "scenes" / "dense_box.toml"
MPIEXEC = Path(sys.executable).parent / "mpiexec"
N = 600        # total steps
K = 330        # restart point: neither on the diagnostics (50) nor on the frame (~104) grid
needs_mpiexec = pytest.mark.skipif(not MPIEXEC.exists(),
                                   reason=f"no mpiexec next to {sys.executable} (pip install mpich)")
# everything in a checkpoint that must be identical ('rebuilds' too: a continuation keeps the
# neighbour-list rebuild schedule, which decides when escaped particles are removed); 'ranks' /
# 'digest' depend on who wrote it
COMPARED_ATTRS = ("step", "time", "dt", "n_total_initial", "removed", "removed_energy",
                  "rebuilds", "skin", "ghost_width", "last_overlap_ratio", "last_contacts",
                  "last_wall_contacts", "layout_version")


def scene_file(tmp_path: Path, name="box.toml", **output) -> Path:
    """dense_box with frames every 0.001 s (~104 steps), both formats, fast progress lines."""
    text = BASE_SCENE.read_text()
    settings = {"interval": "0.001", "formats": '["xdmf", "vtu"]', "progress_every": "0.01",
                "extra_fields": '["f"]'}
    settings.update({k: str(v) for k, v in output.items()})
    text = text.replace("interval = 0.01\n", "")
    block = "".join(f"{k} = {v}\n" for k, v in settings.items())
    text = text.replace("[output]\n", "[output]\n" + block)
    path = tmp_path / name
    path.write_text(text)
    return path


def pdem_run(scene, out, *args, ranks=1, timeout=300, cwd=None):
    cmd = [sys.executable, "-m", "pdem", "run", str(scene), *map(str, args)]
    if out is not None:
        cmd += ["--out", str(out)]
    if ranks > 1:
        cmd = [str(MPIEXEC), "-n", str(ranks)] + cmd
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=cwd)


def ok(proc):
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc


def h5_datasets(path: Path) -> dict:
    out = {}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                out[name] = obj[()]
        f.visititems(visit)
        out["@attrs"] = {k: f.attrs[k] for k in f.attrs}
    return out


# sums over ranks of per-rank running sums (the energy monitor's reference and its removed-energy
# account): their rounding depends on which rank added which part, in an uninterrupted run on
# another rank count as in a continuation (rank 0 takes up the total), so where ranks were
# involved they are compared to 1e-12 (the removed energy per particle is compared bit for bit)
RANK_SUMS = ("bookkeeping/energy_reference", "removed_energy")


def assert_same_checkpoint(a: Path, b: Path, exact_sums: bool = True, same_ranks: bool = True):
    """Every dataset and COMPARED_ATTRS bit for bit; RANK_SUMS to 1e-12 unless ``exact_sums``;
    the grid and cuts of the decomposition only between runs on the same rank count."""
    x, y = h5_datasets(a), h5_datasets(b)
    names = {k for k in x if k.startswith(("particles/", "contacts/", "bookkeeping/"))}
    assert names == {k for k in y if k.startswith(("particles/", "contacts/", "bookkeeping/"))}
    assert {"particles/position", "particles/position_at_build", "contacts/pair_ids",
            "contacts/wall_springs", "bookkeeping/removed_ids"} <= names
    x.update(x.pop("@attrs"))
    y.update(y.pop("@attrs"))
    for k in sorted(names) + list(COMPARED_ATTRS):
        if k.startswith("bookkeeping/decomposition_") and not same_ranks:
            continue
        if k in RANK_SUMS and not exact_sums:
            assert np.allclose(x[k], y[k], rtol=1e-12, atol=0), f"checkpoint {k} differs"
            continue
        assert np.asarray(x[k]).dtype == np.asarray(y[k]).dtype and np.array_equal(x[k], y[k]), \
            f"checkpoint {k} differs"
    assert x["scene/toml"] == y["scene/toml"]


def assert_same_frames(a: Path, b: Path, min_frames=5):
    with h5py.File(a / "particles.h5", "r") as fa, h5py.File(b / "particles.h5", "r") as fb:
        assert sorted(fa["frames"]) == sorted(fb["frames"])
        assert len(fa["frames"]) >= min_frames
        for fr in fa["frames"]:
            ga, gb = fa["frames"][fr], fb["frames"][fr]
            assert sorted(ga) == sorted(gb)
            assert dict(ga.attrs) == dict(gb.attrs)
            for name in ga:
                assert np.array_equal(ga[name][()], gb[name][()]), f"frame {fr} {name}"
    assert (a / "particles.xmf").read_text() == (b / "particles.xmf").read_text()
    import meshio
    pa, pb = read_pvd(a / "particles.pvd"), read_pvd(b / "particles.pvd")
    assert pa == pb
    for _, fname in pa:
        ma, mb = meshio.read(a / fname), meshio.read(b / fname)
        assert np.array_equal(ma.points, mb.points)
        assert sorted(ma.point_data) == sorted(mb.point_data)
        for k in ma.point_data:
            assert np.array_equal(ma.point_data[k], mb.point_data[k]), f"{fname} {k}"
    # no VTU left over from the first part of the run that the continuation did not list
    assert sorted(p.name for p in a.glob("particles_*.vtu")) == \
        sorted(p.name for p in b.glob("particles_*.vtu"))


def read_rows(path: Path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def assert_same_diagnostics(a: Path, b: Path, imbalance: bool = False):
    """Row for row; total_kinetic_energy is a sum whose rounding depends on the row order of the
    particles in memory (which a restart or another rank count changes; the state itself is
    bitwise, above), so it is compared to 1e-12; imbalance and wall_seconds naturally differ.
    max_kinetic_energy_id: while the thrown block flies freely, hundreds of particles have the
    very same kinetic energy, and which of them is named also depends on the row order; so it is
    compared only where the value of the maximum is not shared (the energy itself is bitwise).
    ``imbalance``: compare it too (runs on the same number of ranks with the same slabs)."""
    ra, rb = read_rows(a / "diagnostics.csv"), read_rows(b / "diagnostics.csv")
    assert [r["step"] for r in ra] == [r["step"] for r in rb]
    assert len(ra) > 5
    for x, y in zip(ra, rb):
        for col in x:
            if col == "wall_seconds" or (col == "imbalance" and not imbalance):
                continue
            if col == "max_kinetic_energy_id" and x[col] != y[col]:
                assert x["max_kinetic_energy"] == y["max_kinetic_energy"]
                assert int(x["contacts"]) + int(x["wall_contacts"]) < 10, \
                    f"max KE id differs at step {x['step']} while the block is not free"
                continue
            if col == "total_kinetic_energy":
                assert float(x[col]) == pytest.approx(float(y[col]), rel=1e-12)
            else:
                assert x[col] == y[col], (col, x["step"])


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted serial run of N steps."""
    tmp = tmp_path_factory.mktemp("ref")
    scene = scene_file(tmp)
    ok(pdem_run(scene, tmp / "full", "--steps", N))
    return scene, tmp / "full"


# ------------------------------------------------------------------------------------------
# bit-identical continuation
# ------------------------------------------------------------------------------------------

def test_serial_restart_is_bit_identical(reference, tmp_path):
    scene, full = reference
    out = tmp_path / "split"
    first = ok(pdem_run(scene, out, "--steps", K))
    assert f"checkpoint {out / 'checkpoint.h5'}" in first.stdout
    ck = read_checkpoint(out / "checkpoint.h5")
    assert ck.state["step"] == K and ck.layout_version == LAYOUT_VERSION
    assert len(ck.state["pair_ids"]) > 0, "the test needs contacts with tangential history"
    # continue in place (no --out: the checkpoint's folder)
    second = ok(pdem_run(scene, None, "--restart", out / "checkpoint.h5", "--steps", N - K))
    assert f"restart from {out / 'checkpoint.h5'}: step {K}" in second.stdout
    assert_same_checkpoint(full / "checkpoint.h5", out / "checkpoint.h5")
    assert_same_frames(full, out)
    assert_same_diagnostics(full, out)
    assert (out / "walls.vtu").exists() and (out / "kinetic_energy.png").exists()


@needs_mpiexec
def test_two_ranks_restarted_on_three_is_bit_identical_to_serial(reference, tmp_path):
    scene, full = reference
    out = tmp_path / "par"
    ok(pdem_run(scene, out, "--steps", K, ranks=2))
    assert read_checkpoint(out / "checkpoint.h5").ranks == 2
    second = ok(pdem_run(scene, out, "--restart", out / "checkpoint.h5", "--steps", N - K,
                         ranks=3))
    assert "on 3 rank(s)" in second.stdout and "on 2 rank(s)" in second.stdout
    assert_same_checkpoint(full / "checkpoint.h5", out / "checkpoint.h5", same_ranks=False)
    assert_same_frames(full, out)
    assert_same_diagnostics(full, out)


ESCAPE_SCENE = HERE / "scenes" / "escape_box.toml"
NE = 1200      # total steps of the escape runs
KE = 650       # restart point: after the three largest spheres have left, before most others


@pytest.fixture(scope="module")
def escape_reference(tmp_path_factory):
    """The uninterrupted serial run of escape_box: particles leave the open side of the domain
    and are removed at rebuilds, before and after the restart point."""
    tmp = tmp_path_factory.mktemp("escape")
    scene = tmp / "escape.toml"
    scene.write_text(ESCAPE_SCENE.read_text().replace(
        "interval = 0.01\n", 'interval = 0.002\nformats = ["xdmf", "vtu"]\n'))
    ok(pdem_run(scene, tmp / "full", "--steps", NE))
    return scene, tmp / "full"


@pytest.mark.parametrize("first,second", [
    (1, 1),
    pytest.param(2, 2, marks=needs_mpiexec),
    pytest.param(2, 1, marks=needs_mpiexec),
    pytest.param(2, 3, marks=needs_mpiexec)])
def test_restart_with_escaping_particles_is_exact(escape_reference, tmp_path, first, second):
    """Removal happens at neighbour-list rebuilds, whose schedule depends on the displacement
    since the last build and on the skin (set by the largest sphere of the scene, here gone
    before the restart): a continuation must remove the same particles at the same steps, with
    the same energy, as the uninterrupted run, on the same or another number of ranks."""
    scene, full = escape_reference
    out = tmp_path / "split"
    ok(pdem_run(scene, out, "--steps", KE, ranks=first))
    at_restart = read_checkpoint(out / "checkpoint.h5").state
    final = read_checkpoint(full / "checkpoint.h5").state
    # the case under test: the largest spheres (ids 400-402) are gone at the restart, and more
    # particles leave after it
    assert {400, 401, 402} <= set(at_restart["removed_ids"].tolist())
    assert at_restart["radius"].max() == 0.0025
    assert 3 < at_restart["removed"] < final["removed"] - 10
    ok(pdem_run(scene, None, "--restart", out / "checkpoint.h5", "--steps", NE - KE,
                ranks=second))
    # (the reference ran on 1 rank)
    assert_same_checkpoint(full / "checkpoint.h5", out / "checkpoint.h5",
                           exact_sums=first == second == 1, same_ranks=second == 1)
    assert_same_frames(full, out, min_frames=4)
    assert_same_diagnostics(full, out)
    rows = read_rows(out / "diagnostics.csv")
    assert int(rows[-1]["removed"]) == final["removed"]
    # what each removed particle carried out (compared bit for bit above) adds up to the
    # monitor's account (no inlet here, which would book inserted energy into it)
    ck = read_checkpoint(out / "checkpoint.h5").state
    assert len(ck["removed_energies"]) == ck["removed"]
    assert math.fsum(ck["removed_energies"]) == pytest.approx(ck["removed_energy"], rel=1e-12)


@needs_mpiexec
def test_restart_on_as_many_ranks_keeps_the_balanced_slabs(escape_reference, tmp_path):
    """On the same rank count a continuation takes up the slab cuts the load balancer had
    moved, so every rank owns what it owned in the uninterrupted run: the imbalance column
    matches too."""
    scene, _ = escape_reference
    ok(pdem_run(scene, tmp_path / "full", "--steps", NE, ranks=2))
    out = tmp_path / "split"
    ok(pdem_run(scene, out, "--steps", KE, ranks=2))
    state = read_checkpoint(out / "checkpoint.h5").state
    assert state["decomposition_grid"].tolist() == [2, 1, 1]
    cuts = saved_cuts(state)[0]
    lo, hi = cuts[0], cuts[-1]
    assert len(cuts) == 3 and abs(cuts[1] - 0.5 * (lo + hi)) > 1e-3, "the slabs were rebalanced"
    ok(pdem_run(scene, None, "--restart", out / "checkpoint.h5", "--steps", NE - KE, ranks=2))
    assert_same_checkpoint(tmp_path / "full" / "checkpoint.h5", out / "checkpoint.h5",
                           exact_sums=False)
    assert_same_diagnostics(tmp_path / "full", out, imbalance=True)
    rows = read_rows(out / "diagnostics.csv")
    assert len({r["imbalance"] for r in rows}) > 2


def test_restart_to_the_scene_end_and_for_a_duration(reference, tmp_path):
    scene, full = reference
    dt = read_checkpoint(full / "checkpoint.h5").state["dt"]
    out = tmp_path / "o"
    ok(pdem_run(scene, out, "--steps", K))
    # --duration T: T more seconds
    ok(pdem_run(scene, out, "--restart", out / "checkpoint.h5", "--duration", 50 * dt))
    assert read_checkpoint(out / "checkpoint.h5").state["step"] == K + 50
    # neither: to the scene's duration; a scene that differs only in [output] and duration is
    # the same physics and is accepted
    end = K + 50 + 70
    shorter = Path(str(scene).replace(".toml", "-short.toml"))
    shorter.write_text(scene.read_text().replace("duration = 0.05", f"duration = {end * dt!r}")
                       .replace("diagnostics_every = 50", "diagnostics_every = 25"))
    ok(pdem_run(shorter, out, "--restart", out / "checkpoint.h5"))
    assert read_checkpoint(out / "checkpoint.h5").state["step"] == end
    # already at the end: 0 steps, nothing changes
    proc = ok(pdem_run(shorter, out, "--restart", out / "checkpoint.h5"))
    assert "0 steps" in proc.stdout
    assert read_checkpoint(out / "checkpoint.h5").state["step"] == end


def test_checkpoint_contents(reference):
    scene, full = reference
    with h5py.File(full / "checkpoint.h5", "r") as f:
        assert f.attrs["format"] == "pdem-checkpoint"
        assert int(f.attrs["layout_version"]) == LAYOUT_VERSION
        import pdem
        assert f.attrs["pdem_version"] == pdem.__version__
        assert int(f.attrs["step"]) == N
        ids = f["particles/id"][()]
        assert np.array_equal(ids, np.arange(420))
        for name in ("position", "v", "omega", "f", "torque"):
            assert f["particles"][name].shape == (420, 3)
        pairs = f["contacts/pair_ids"][()]
        assert pairs.shape[1] == 2 and np.all(pairs[:, 0] < pairs[:, 1])
        assert f["contacts/pair_springs"].shape == (len(pairs), 3)
        assert f["contacts/wall_springs"].shape == (420, 6, 3)
        assert len(f["random"]) == 0 and len(f["insertion"]) == 0   # no inlet in this scene
        assert f["scene/toml"].asstr()[()] == scene.read_text()
        assert '"stiffness_reduction"' in f["scene/resolved"].asstr()[()]
    assert not list(full.glob(".checkpoint.h5.*")), "temporary file left behind"


# ------------------------------------------------------------------------------------------
# refused checkpoints: exit 2, one clear line, no traceback, nothing run
# ------------------------------------------------------------------------------------------

def assert_refused(proc, *needles):
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr + proc.stdout
    assert "error: cannot restart:" in proc.stderr, proc.stderr
    assert "step " not in proc.stdout, "a refused restart must not run"
    for n in needles:
        assert n in proc.stderr, (n, proc.stderr)


@pytest.fixture
def checkpoint_copy(reference, tmp_path):
    scene, full = reference
    dst = tmp_path / "ck"
    dst.mkdir()
    data = (full / "checkpoint.h5").read_bytes()
    (dst / "checkpoint.h5").write_bytes(data)
    return scene, dst / "checkpoint.h5", data


@pytest.mark.parametrize("keep", [0.5, 0.98, 100])
def test_truncated_checkpoint_is_refused(checkpoint_copy, keep):
    scene, path, data = checkpoint_copy
    n = int(len(data) * keep) if keep < 1 else keep
    path.write_bytes(data[:n])
    proc = pdem_run(scene, path.parent / "o", "--restart", path, "--steps", 5)
    assert_refused(proc, str(path), "truncated or corrupt")
    assert not (path.parent / "o").exists()


def test_corrupt_checkpoint_data_is_refused(checkpoint_copy):
    scene, path, data = checkpoint_copy
    with h5py.File(path, "r") as f:
        offset = f["particles/position"].id.get_offset()
    damaged = bytearray(data)
    damaged[offset + 100:offset + 108] = b"\x00\xff" * 4   # inside the raw position data
    path.write_bytes(bytes(damaged))
    assert_refused(pdem_run(scene, None, "--restart", path, "--steps", 5),
                   "corrupt checkpoint", "SHA-256")


def test_other_layout_version_is_refused(checkpoint_copy):
    scene, path, _ = checkpoint_copy
    with h5py.File(path, "a") as f:
        f.attrs["layout_version"] = LAYOUT_VERSION + 1
        f.attrs["pdem_version"] = "9.9.9"
    assert_refused(pdem_run(scene, None, "--restart", path, "--steps", 5),
                   f"layout version {LAYOUT_VERSION + 1}", "pdem 9.9.9",
                   f"reads layout version {LAYOUT_VERSION} only")


def test_not_a_checkpoint_is_refused(reference, tmp_path):
    scene, full = reference
    assert_refused(pdem_run(scene, None, "--restart", tmp_path / "nope.h5"),
                   "no such checkpoint file")
    assert_refused(pdem_run(scene, None, "--restart", full / "particles.h5"),
                   "not a pdem checkpoint")
    (tmp_path / "text.h5").write_text("hello")
    assert_refused(pdem_run(scene, None, "--restart", tmp_path / "text.h5"),
                   "not a readable HDF5 file")


def test_checkpoint_of_another_scene_is_refused(reference, tmp_path):
    scene, full = reference
    other = tmp_path / "stickier.toml"
    other.write_text(scene.read_text().replace("friction = 0.3", "friction = 0.5"))
    proc = pdem_run(other, None, "--restart", full / "checkpoint.h5", "--steps", 5)
    assert_refused(proc, "belongs to another scene", f"'{scene.stem}' ({scene}",
                   f"'stickier' ({other}", "interactions[0].friction (0.3 vs 0.5)")
    proc = pdem_run("two-spheres", None, "--restart", full / "checkpoint.h5", "--steps", 5)
    assert_refused(proc, "belongs to another scene", "'two-spheres' (<embedded two-spheres>")


@needs_mpiexec
def test_refusal_on_two_ranks_is_one_message(checkpoint_copy):
    scene, path, data = checkpoint_copy
    path.write_bytes(data[: len(data) // 2])
    proc = pdem_run(scene, None, "--restart", path, ranks=2, timeout=120)
    assert_refused(proc, "truncated or corrupt")
    assert proc.stderr.count("error:") == 1, proc.stderr


def test_restart_with_another_dt_is_refused(reference):
    scene, full = reference
    proc = pdem_run(scene, None, "--restart", full / "checkpoint.h5", "--dt", "1e-6")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "differs from the checkpoint's dt" in proc.stderr


def test_read_checkpoint_api_raises_checkpoint_error(tmp_path):
    with pytest.raises(CheckpointError, match="no such checkpoint file"):
        read_checkpoint(tmp_path / "missing.h5")


# ------------------------------------------------------------------------------------------
# signals and crashes
# ------------------------------------------------------------------------------------------

def start_and_signal(cmd, sig, cwd):
    """Start ``cmd``, send ``sig`` once the first progress line has been printed (the run is
    then in its step loop); return (returncode, stdout, stderr)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=cwd)
    lines = []
    try:
        for line in proc.stdout:
            lines.append(line)
            if line.startswith("step "):
                proc.send_signal(sig)
                break
        out, err = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, "".join(lines) + out, err


@pytest.mark.parametrize("sig,code,ranks", [(signal.SIGTERM, 143, 1), (signal.SIGINT, 130, 1),
                                            pytest.param(signal.SIGTERM, 143, 2,
                                                         marks=needs_mpiexec)])
def test_signal_writes_a_checkpoint_the_run_continues_from(tmp_path, sig, code, ranks):
    scene = scene_file(tmp_path)
    out = tmp_path / "sig"
    cmd = [sys.executable, "-m", "pdem", "run", str(scene), "--steps", "100000", "--out", str(out)]
    if ranks > 1:
        cmd = [str(MPIEXEC), "-n", str(ranks)] + cmd
    rc, stdout, stderr = start_and_signal(cmd, sig, tmp_path)
    assert rc == code, (rc, stdout, stderr)
    assert "Traceback" not in stderr
    name = signal.Signals(sig).name
    assert f"interrupted by {name} at step" in stdout
    assert f"checkpoint written to {out / 'checkpoint.h5'}" in stdout
    assert f"--restart {out / 'checkpoint.h5'}" in stdout
    ck = read_checkpoint(out / "checkpoint.h5")
    stop = ck.state["step"]
    assert 0 < stop < 100000 and stop % 50 == 0   # stopped at a diagnostics step
    # continue 120 more steps and compare with an uninterrupted run of stop + 120 steps
    ok(pdem_run(scene, None, "--restart", out / "checkpoint.h5", "--steps", 120))
    ok(pdem_run(scene, tmp_path / "ref", "--steps", stop + 120))
    assert_same_checkpoint(tmp_path / "ref" / "checkpoint.h5", out / "checkpoint.h5")
    assert_same_diagnostics(tmp_path / "ref", out)


def test_killed_run_continues_from_its_periodic_checkpoint(tmp_path):
    scene = scene_file(tmp_path, checkpoint_interval="0.0005")   # every ~52 steps
    out = tmp_path / "crash"
    proc = subprocess.Popen([sys.executable, "-m", "pdem", "run", str(scene), "--steps",
                             "100000", "--out", str(out)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, cwd=tmp_path)
    try:
        deadline = time.time() + 120
        while not (out / "checkpoint.h5").exists() and time.time() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)
    finally:
        proc.kill()                                               # SIGKILL: no chance to clean up
        proc.wait()
    ck = read_checkpoint(out / "checkpoint.h5")
    stop = ck.state["step"]
    every = int(round(0.0005 / ck.state["dt"]))
    assert stop > 0 and stop % every == 0
    ok(pdem_run(scene, None, "--restart", out / "checkpoint.h5", "--steps", 150))
    ok(pdem_run(scene, tmp_path / "ref", "--steps", stop + 150))
    assert_same_checkpoint(tmp_path / "ref" / "checkpoint.h5", out / "checkpoint.h5")
    assert_same_frames(tmp_path / "ref", out, min_frames=2)
    assert_same_diagnostics(tmp_path / "ref", out)


def test_pour_restart_continues_insertion_identically(tmp_path):
    """The embedded pour scene: an inlet inserts batches at random places (every 0.0175 s,
    i.e. steps 0 and 3500); the restart at step 2000 must carry the insertion progress and the
    random-generator state, so the second batch lands exactly where it lands without restart."""
    ok(pdem_run("pour", tmp_path / "full", "--steps", 4000, "--no-frames"))
    ok(pdem_run("pour", tmp_path / "split", "--steps", 2000, "--no-frames"))
    with h5py.File(tmp_path / "split" / "checkpoint.h5", "r") as f:
        assert '"inserted": 35' in f["insertion/state"].asstr()[()]
    ok(pdem_run("pour", None, "--restart", tmp_path / "split" / "checkpoint.h5", "--steps", 2000,
                "--no-frames"))
    assert_same_checkpoint(tmp_path / "full" / "checkpoint.h5",
                           tmp_path / "split" / "checkpoint.h5")
    a = h5_datasets(tmp_path / "full" / "checkpoint.h5")
    b = h5_datasets(tmp_path / "split" / "checkpoint.h5")
    assert a["insertion/state"] == b["insertion/state"] and b"\"inserted\": 70" in a["insertion/state"]
    assert len(a["particles/id"]) == 70


def test_a_scene_resolved_before_later_keys_compares_equal():
    """A checkpoint written before domain.periodic, cylinder and moving-wall keys, radius
    distributions and fixed particles existed holds a resolved scene without them: read back,
    they get their old values, so its physics equals the same scene's today (and not when one
    of them really differs)."""
    import copy
    from pdem.io.checkpoint import LATER_KEYS, physics_digest, resolved_scene, with_later_keys
    from pdem.scene import load_scene
    full = resolved_scene(load_scene("sandpile"))
    old = copy.deepcopy(full)
    for section, keys in LATER_KEYS.items():
        part = old.get(section)
        for table in part if isinstance(part, list) else [part]:
            for key in keys:
                table.pop(key, None)
    assert physics_digest(old) != physics_digest(full)
    assert physics_digest(with_later_keys(copy.deepcopy(old))) == physics_digest(full)
    periodic = copy.deepcopy(full)
    periodic["domain"]["periodic"] = [True, False, False]
    assert physics_digest(with_later_keys(copy.deepcopy(old))) != physics_digest(periodic)
