"""Pure helpers of scripts/bench used by ``--vs liggghts`` / ``--vs lammps`` (no external
codes are run here)."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"
sys.path.insert(0, str(SCRIPTS))
from bench import beds, compare, other_codes  # noqa: E402


def test_runs_as_a_folder():
    """``python scripts/bench`` runs the package's __main__ (the options, here their help)."""
    out = subprocess.run([sys.executable, str(SCRIPTS / "bench"), "--help"], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "Throughput benchmark of pdem" in out.stdout and "--update-benchmarks" in out.stdout


def test_data_file_round_trips_positions_exactly(tmp_path):
    rng = np.random.default_rng(3)
    pos = rng.uniform(0.0, 0.2, size=(257, 3))
    pos[0] = (1e-17, 0.1 + 1e-16, 0.3)      # values whose short repr differs from %g
    path = tmp_path / "bed.data"
    other_codes.write_lammps_data(path, pos, 0.003, 4000.0, (-0.01, -0.01, -0.01),
                                  (0.21, 0.04, 0.4))
    back = other_codes.read_lammps_data(path)
    assert np.array_equal(back["position"], pos)          # bit for bit
    assert back["id"].tolist() == list(range(1, 258))
    assert set(back["type"].tolist()) == {1}
    assert np.all(back["diameter"] == 0.006) and np.all(back["density"] == 4000.0)
    assert back["lo"] == (-0.01, -0.01, -0.01) and back["hi"] == (0.21, 0.04, 0.4)
    assert back["atom_types"] == 2


def test_data_file_accepts_numpy_scalars(tmp_path):
    # repr(np.float64(x)) is "np.float64(x)" in NumPy 2: the writer must not leak it
    pos = np.array([[0.1, 0.2, 0.3]])
    path = tmp_path / "one.data"
    other_codes.write_lammps_data(path, pos, np.float64(0.003), np.float64(4000.0),
                            np.zeros(3), np.ones(3))
    assert "np.float64" not in path.read_text()
    assert np.array_equal(other_codes.read_lammps_data(path)["position"], pos)


def test_box_bounds_match_scene_text():
    from pdem.scene import parse_scene
    for n in (4000, 32000):
        scene = parse_scene(beds.scene_text(n, 5e-6))
        lo, hi = beds.box_bounds(n)
        assert tuple(scene.domain.lo) == pytest.approx(lo)
        assert tuple(scene.domain.hi) == pytest.approx(hi)


def test_parse_loop_times_and_thermo():
    log = """Step Atoms c_ke c_rke c_cns
       0     4000                    0                    0                18810
     100     4000    3.5e-09    2.4e-09                18756
Loop time of 1.3493 on 1 procs for 100 steps with 4000 atoms, finish time Mon Dec 14
    Step    Atoms             ke            rke            cns
     100     4000    3.5e-09    2.4e-09                18756
     200     4000    4.5e-09    2.5e-09                18760
Loop time of 2.5e+00 on 2 procs for 100 steps with 4000 atoms

"""
    loops = other_codes.parse_loop_times(log)
    assert loops == [{"wall_s": 1.3493, "procs": 1, "steps": 100, "atoms": 4000},
                     {"wall_s": 2.5, "procs": 2, "steps": 100, "atoms": 4000}]
    th = other_codes.parse_thermo(log, ("step", "atoms", "ke", "rke", "cns"))
    assert sorted(th) == [0, 100, 200]
    assert th[200]["ke"] == 4.5e-09 and th[100]["cns"] == 18756


def test_contact_pairs_match_brute_force():
    rng = np.random.default_rng(7)
    pos = rng.uniform(0.0, 0.03, size=(400, 3))
    i, j, d = other_codes.contact_pairs(pos, 0.006)
    got = set(zip(i.tolist(), j.tolist()))
    dist = np.sqrt(((pos[:, None, :] - pos[None, :, :]) ** 2).sum(-1))
    want = {(a, b) for a in range(400) for b in range(a + 1, 400) if dist[a, b] < 0.006}
    assert got == want
    assert np.allclose(d, dist[i, j])


def test_bed_contacts_counts_walls():
    r, lx, ly = 0.003, 0.2, 0.03
    pos = np.array([[0.1, 0.015, 0.0029],      # floor
                    [0.0029, 0.015, 0.1],      # left
                    [0.1971, 0.0029, 0.1],     # right and front
                    [0.1, 0.015, 0.05], [0.1, 0.015, 0.0559]])   # one pair, 1e-4 overlap
    out = other_codes.bed_contacts(pos, r, lx, ly)
    assert out["wall_contacts"] == 4 and out["contacts"] == 1
    assert out["max_overlap"] == pytest.approx(1e-4)


def test_lammps_coefficients_reproduce_pdem_contact_law():
    k = other_codes.model_constants()
    for key in ("pp", "pw"):
        c = k[key]
        delta_ref = 1e-7
        co = other_codes.lammps_hertz_coefficients(**c, zeta=k["zeta"], delta_ref=delta_ref)
        R, M = c["R_eff"], c["M_eff"]
        for delta in (1e-8, 1e-7, 1e-6):
            s = math.sqrt(R * delta)
            # elastic parts: LAMMPS sqrt(R* d) Kn d == pdem 4/3 E* sqrt(R* d) d at every overlap
            assert s * co["kn"] * delta == pytest.approx(4 / 3 * c["E_eff"] * s * delta, rel=1e-12)
            assert s * co["kt"] == pytest.approx(8 * c["G_eff"] * s, rel=1e-12)
        # dashpots: equal at the reference overlap
        s = math.sqrt(R * delta_ref)
        pdem_cn = 2 * k["zeta"] * math.sqrt(4 / 3 * c["E_eff"] * s * M)
        pdem_ct = 2 * k["zeta"] * math.sqrt(8 * c["G_eff"] * s * M)
        assert s * M * co["gamman"] == pytest.approx(pdem_cn, rel=1e-12)
        assert s * M * co["gammat"] == pytest.approx(pdem_ct, rel=1e-12)
    # alumina on alumina: E* = E/10 / (2 (1 - nu^2)); the LAMMPS doc's Kn = 4G/(3(1-nu)) with
    # G = E/(2(1+nu)) is the same number
    E, nu = 38e9, 0.23
    assert other_codes.lammps_hertz_coefficients(**k["pp"], zeta=0.0, delta_ref=1e-7)["kn"] == \
        pytest.approx(4 * (E / (2 * (1 + nu))) / (3 * (1 - nu)), rel=1e-12)


def test_inputs_name_the_model():
    lg = other_codes.liggghts_input("bed.data", 4000, 5e-6, 500, 2000, 3, "final.dump")
    for needle in ("atom_style granular", "pair_style gran model hertz tangential history",
                   "neighbor 0.0009 bin", "neigh_modify delay 0", "timestep 5e-06",
                   "youngsModulus peratomtype 38000000000.0 7000000000.0",
                   "poissonsRatio peratomtype 0.23 0.25", "primitive type 2 zplane 0.0",
                   "primitive type 2 xplane 0.2", "primitive type 2 yplane 0.03",
                   "coefficientFriction peratomtypepair 2 0.092"):
        assert needle in lg, needle
    assert lg.count("wall/gran") == 5 and lg.count("\nrun 2000") == 3
    lm, co = other_codes.lammps_input("bed.data", 4000, 5e-6, 500, 2000, 3, "final.dump", 1e-7)
    assert "pair_style gran/hertz/history" in lm and "atom_style sphere" in lm
    assert "zplane 0.0 NULL" in lm and "xplane 0.0 0.2" in lm and "yplane 0.0 0.03" in lm
    assert co["pp"]["kn"] > co["pw"]["kn"] > 0


def test_missing_codes_are_installed_only_when_agreed():
    """--vs with LIGGGHTS/LAMMPS missing: nothing is installed unless --install or a "y" at the
    prompt; what is still missing is returned so that the script can say how to install it."""
    installed = set()
    calls = []

    def which(name):
        return f"/usr/bin/{name}" if name in installed else None

    def run(cmd, env=None):
        calls.append(cmd)
        if "install" in cmd:
            installed.update({"liggghts": "liggghts", "lammps": "lmp"}[p] for p in cmd
                             if p in ("liggghts", "lammps"))

    codes = ["liggghts", "lammps"]
    assert other_codes.ensure_codes(codes, False, None, which, run) == codes and calls == []
    assert other_codes.ensure_codes(codes, False, lambda q: "n", which, run) == codes and calls == []
    assert other_codes.ensure_codes(codes, False, lambda q: "y", which, run) == []
    assert any("apt-get" in c and "install" in c and "liggghts" in c and "lammps" in c
               for c in calls)
    calls.clear()
    assert other_codes.ensure_codes(codes, True, None, which, run) == [] and calls == []  # present now


# ------------------------------------------------------------------------------------------
# the --vs physics check on synthetic rows
# ------------------------------------------------------------------------------------------

# (N, code, KE pdem / other after the warm-up and at the last step, pair contacts pdem / other
# at both, wall contacts pdem / other): the run recorded in BENCHMARKS.md
RECORDED = [
    (4000, "liggghts", (2.800e-09, 2.715e-09), (2.380e-10, 3.336e-10), (9431, 9428), (9444, 9437), (1436, 1438)),
    (4000, "lammps", (2.800e-09, 1.455e-08), (2.380e-10, 5.479e-10), (9431, 9424), (9444, 9440), (1436, 1429)),
    (32000, "liggghts", (5.287e-08, 5.347e-08), (4.737e-07, 4.733e-07), (80922, 80922), (80950, 80948), (5721, 5720)),
    (32000, "lammps", (5.287e-08, 6.700e-08), (4.737e-07, 5.132e-07), (80922, 80910), (80950, 80912), (5721, 5719)),
    (128000, "liggghts", (3.560e-06, 3.563e-06), (1.017e-05, 1.016e-05), (332427, 332449), (332548, 332566), (13694, 13696)),
    (128000, "lammps", (3.560e-06, 3.590e-06), (1.017e-05, 1.020e-05), (332427, 332384), (332548, 332456), (13694, 13695)),
]
MASS = 4.0 / 3.0 * math.pi * 0.003 ** 3 * 4000.0


def vs_row(n, code, ke_w, ke_l, c_w, c_l, walls):
    return {"size": n, "code": code, "warmup_step": 500, "last_step": 2000,
            "pdem_ke_warmup": ke_w[0], "other_ke_warmup": ke_w[1],
            "pdem_ke_last": ke_l[0], "other_ke_last": ke_l[1],
            "pdem_contacts_warmup": c_w[0], "other_contacts_warmup": c_w[1],
            "pdem_contacts_last": c_l[0], "other_contacts_last": c_l[1],
            "pdem_wall_last": walls[0], "other_dump": {"wall_contacts": walls[1]}}


def check(rows):
    return compare.vs_check(rows, 0.005, 0.05, 1e-4, 0.01, MASS)


def test_rms_speed():
    assert compare.rms_speed(0.5 * MASS * 4.0 * 10, 10, MASS) == pytest.approx(2.0)


def test_vs_check_passes_the_recorded_comparison():
    assert check([vs_row(*r) for r in RECORDED]) == []


def test_vs_check_catches_what_a_factor_of_ten_let_through():
    # a bed in motion (rms speed 0.1 m/s): KE off by 25 % (speed by 12 %) and by 5x
    ke = 0.5 * 4000 * MASS * 0.1 ** 2
    for factor in (1.25, 5.0):
        bad = check([vs_row(4000, "lammps", (ke, ke), (ke, factor * ke), (9431, 9431),
                            (9444, 9444), (1436, 1436))])
        assert len(bad) == 1 and "rms speed" in bad[0] and "step 2000" in bad[0], bad
    # the same 5 % in speed passes (KE x 1.1025)
    assert check([vs_row(4000, "lammps", (ke, ke), (ke, 1.049 ** 2 * ke), (9431, 9431),
                         (9444, 9444), (1436, 1436))]) == []


def test_vs_check_at_rest_tolerates_the_residual_jiggle_only():
    # a bed at rest: 0.05 mm/s vs 0.12 mm/s passes (the floor), 0.05 vs 0.2 mm/s does not
    ke = lambda v: 0.5 * 4000 * MASS * v ** 2
    ok = vs_row(4000, "lammps", (ke(5e-5), ke(1.2e-4)), (ke(5e-5), ke(5e-5)), (9431, 9431),
                (9444, 9444), (1436, 1436))
    assert check([ok]) == []
    bad = check([{**ok, "other_ke_warmup": ke(2e-4)}])
    assert len(bad) == 1 and "step 500: rms speed" in bad[0], bad


def test_vs_check_contacts():
    base = dict(ke_w=(1e-8, 1e-8), ke_l=(1e-8, 1e-8))
    assert check([vs_row(4000, "liggghts", **base, c_w=(10000, 10049), c_l=(10000, 9951),
                         walls=(1000, 1010))]) == []
    bad = check([vs_row(4000, "liggghts", **base, c_w=(10000, 10051), c_l=(10000, 9900),
                        walls=(1000, 1011))])
    assert len(bad) == 3
    assert "step 500: pair contacts 10051 vs pdem 10000 (> 0.5 %)" in bad[0]
    assert "step 2000: pair contacts 9900" in bad[1]
    assert "wall contacts 1011 vs pdem 1000 (> 1 %)" in bad[2]
