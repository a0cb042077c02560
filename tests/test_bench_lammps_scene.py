"""``scripts/bench --scene chute --vs lammps``: the gran/hooke/history input written from the
chute scene (pair style, coefficients from their formulas, the frozen base, the periodic box),
the refusal of scenes it cannot express, the report block, and (where ``lmp`` is installed) a
short LAMMPS run on pdem's initial state. Nothing here is timed."""
from __future__ import annotations

import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"
sys.path.insert(0, str(SCRIPTS))
from bench import report, scene_bench, scene_lammps, scene_lammps_input  # noqa: E402
from bench.scene_input import UnsupportedScene  # noqa: E402

from pdem.core.damping import damping_ratio  # noqa: E402
from pdem.scene import load_scene  # noqa: E402

R = 0.001                                   # the chute's spheres [m]
MASS = 2500.0 * 4.0 / 3.0 * math.pi * R ** 3
GRAVITY = (4.30042, 0.0, -8.81717)
DT = 2e-6


def _lines(text, prefix):
    return [s for s in text.splitlines() if s.startswith(prefix)]


@pytest.fixture(scope="module")
def chute():
    scene = load_scene("chute")
    return scene, scene_lammps_input.lammps_scene_input(scene, "initial.data", 5000)


def _expected_coefficients():
    """The mapping from the formulas: kn = linear_stiffness; gamman = 2 zeta sqrt(kn / M*);
    kt = 8 G* sqrt(R* delta_ref), G = E / (2 (1 + nu)), G* = G / (2 (2 - nu)) for one
    material; delta_ref = (2000 m |g_z| / (Lx Ly)) d^2 / 2 / kn; gammat = 2 zeta sqrt(kt / M*)."""
    kn, m_eff, r_eff = 1e4, MASS / 2.0, R / 2.0
    zeta = damping_ratio("restitution", "linear", 0.4)
    g_shear = 7e8 / (2.0 * 1.25)
    g_eff = g_shear / (2.0 * (2.0 - 0.25))
    delta = 2000 * MASS * 8.81717 / (0.05916 * 0.02856) * (2 * R) ** 2 / 2.0 / kn
    kt = 8.0 * g_eff * math.sqrt(r_eff * delta)
    return {"kn": kn, "kt": kt, "gamman": 2 * zeta * math.sqrt(kn / m_eff),
            "gammat": 2 * zeta * math.sqrt(kt / m_eff), "delta_ref": delta}


def test_chute_pair_style_and_coefficients(chute):
    _, inp = chute
    want = _expected_coefficients()
    for k, v in want.items():
        assert inp.coefficients[k] == pytest.approx(v, rel=1e-12), k
    (line,) = _lines(inp.text, "pair_style ")
    f = line.split()
    assert f[:2] == ["pair_style", "gran/hooke/history"] and f[-1] == "limit_damping"
    kn, kt, gn, gt, mu, damp = (float(x) for x in f[2:8])
    assert (kn, mu, damp) == (1e4, 0.5, 1.0)
    assert kt == pytest.approx(want["kt"], rel=1e-12)
    assert gn == pytest.approx(want["gamman"], rel=1e-12)
    assert gt == pytest.approx(want["gammat"], rel=1e-12)
    # the stiffness the scene's comment quotes: about 2/7 kn at the layer's static overlaps
    assert 0.15 < kt / kn < 2.0 / 7.0 + 0.05
    assert _lines(inp.text, "pair_coeff") == ["pair_coeff * *"]


def test_chute_box_base_gravity_and_run(chute):
    _, inp = chute
    t = inp.text
    for line in ("units si", "atom_style sphere", "boundary p p f", "newton off",
                 "comm_modify vel yes", "read_data initial.data", "timestep 2e-06",
                 "neighbor 0.0003 bin", "neigh_modify delay 0 every 1 check yes",
                 "group base id 1:406", "group layer subtract all base", "fix freeze base freeze",
                 "fix integr all nve/sphere", "thermo 500", "run 5000"):
        assert line in t.splitlines(), line
    assert inp.dt == DT and inp.skin == pytest.approx(0.3 * R)
    assert inp.base_ids == list(range(1, 407))
    (grav,) = _lines(t, "fix grav ")
    f = grav.split()
    assert f[:4] == ["fix", "grav", "all", "gravity"] and f[5] == "vector"
    assert float(f[4]) == pytest.approx(math.hypot(*GRAVITY), rel=1e-12)
    assert tuple(float(x) for x in f[6:9]) == GRAVITY
    lines = t.splitlines()
    assert lines.index(grav) < lines.index("fix freeze base freeze")   # freeze zeroes it after
    assert "dump frames all custom 5000 frames/frame_*.dump" in t   # every output.interval
    assert _lines(t, "write_dump all custom final.dump")
    # the header states the source and every difference
    assert "docs.lammps.org/pair_gran.html" in t.splitlines()[0]
    header = [s for s in t.splitlines() if s.startswith("# differs from pdem: ")]
    assert len(header) == len(inp.notes) >= 5
    assert any("m_eff is the free sphere's mass" in s for s in header)
    assert any("kt is constant" in s for s in header)
    assert any("periodic box step by step" in s for s in header)


def test_id_ranges():
    assert scene_lammps_input.id_ranges([7, 1, 2, 3, 9, 10]) == ["1:3", "7", "9:10"]
    assert scene_lammps_input.id_ranges([]) == []


def test_refuses_what_it_cannot_express():
    with pytest.raises(UnsupportedScene) as err:
        scene_lammps_input.lammps_scene_input(load_scene("sandpile"), "x.data", 10)
    msg = str(err.value)
    assert "cannot express" in msg and "contact.normal = 'hertz'" in msg
    assert "wall(s)" in msg and "inlet(s)" in msg and "2 materials" in msg
    chute = load_scene("chute", overrides=('contact.rolling="constant_torque"',
                                           "interactions.0.rolling_friction=0.1"))
    with pytest.raises(UnsupportedScene, match="contact.rolling = 'constant_torque'"):
        scene_lammps_input.lammps_scene_input(chute, "x.data", 10)


def test_cli_refusal_is_exit_2(tmp_path):
    out = subprocess.run([sys.executable, str(SCRIPTS / "bench"), "--scene", "chute",
                          "--set", 'contact.tangential="none"', "--vs", "lammps",
                          "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 2, out.stdout + out.stderr
    assert "LAMMPS writer cannot express" in out.stderr
    assert "contact.tangential = 'none'" in out.stderr


def test_lammps_sections():
    log = """Loop time of 0.365733 on 1 procs for 2000 steps with 2406 atoms

Section |  min time  |  avg time  |  max time  |%varavg| %total
---------------------------------------------------------------
Pair    | 0.093223   | 0.093223   | 0.093223   |   0.0 | 25.49
Neigh   | 0          | 0          | 0          |   0.0 |  0.00
Other   |            | 0.03619    |            |       |  9.90

Nlocal:        2406.00 ave        2406 max        2406 min
"""
    assert scene_lammps.lammps_sections(log) == {"Pair": pytest.approx(0.2549), "Neigh": 0.0,
                                                 "Other": pytest.approx(0.099)}


def test_layer_stats_closed_form():
    pos = np.array([[0, 0, 1.0], [0, 0, 3.0], [0, 0, 0.5]])
    vel = np.array([[1.0, 0, 0], [3.0, 4.0, 0], [9.0, 9.0, 9.0]])
    omega = np.array([[0, 0, 2.0], [0, 0, 0], [5.0, 0, 0]])
    s = scene_lammps.layer_stats(pos, vel, omega, [0.1, 0.1, 0.1], [2.0, 2.0, 2.0],
                                 np.array([True, True, False]))
    assert s == {"layer": 2, "mean_vx": 2.0, "mean_z": 2.0, "ke": 0.5 * 2 * (1 + 25),
                 "rke": pytest.approx(0.5 * 0.4 * 2 * 0.01 * 4)}


def test_report_block_and_benchmarks_update(tmp_path, monkeypatch, chute):
    scene, inp = chute

    def run(code, s):
        r = {"wall_s": s, "ranks": 1, "final": {"contacts": 10},
             "final_stats": {"layer": 2000, "mean_vx": 0.1, "mean_z": 0.01, "ke": 1e-3,
                             "rke": 1e-4}}
        if code == "pdem":
            timers = dict.fromkeys(scene_bench.PDEM_TIMERS, 0.0)
            timers["pairs"] = 0.25 * s
            return {**r, "particle_steps_per_s_run": 2406 * 1000 / s, "steps": 1000,
                    "rebuilds": 3, "phases": [{"timers": timers, "python_s": 0.5 * s,
                                                "cpu_s": 0.8 * s}]}
        return {**r, "particle_steps_per_s": 2406 * 1000 / s, "cpu_share": 0.9, "steps": 1000,
                "thermo_end": {"cns": 22.0}, "final": r["final_stats"], "neighbour_builds": 4,
                "sections": {"Pair": 0.6, "Neigh": 0.1, "Comm": 0.1, "Modify": 0.15,
                             "Output": 0.0, "Other": 0.05}}

    series = {1: [{"pdem": run("pdem", 10.0), "lammps": run("lammps", 5.0)},
                  {"pdem": run("pdem", 10.0), "lammps": run("lammps", 7.0)},
                  {"pdem": run("pdem", 10.0), "lammps": None}]}
    (row,) = scene_lammps.speed_rows(series)
    assert row["ratios"] == [0.5, 0.7] and row["ratio_median"] == pytest.approx(0.6)

    class A:
        rounds = 2
    info = {"cpu": "cpu", "cores": 2, "loadavg": (2.5, 0, 0), "git": "abc", "source_sha1": "s",
            "python": "3", "numba": "0"}
    text = scene_lammps.render(series, scene, DT, 1000, A, info, "v", "cmd", 3.0, inp.notes,
                               inp.coefficients)
    assert text.startswith(scene_lammps.LAMMPS_BEGIN) and text.endswith(scene_lammps.LAMMPS_END)
    assert "| 1 | 10.0, 10.0 | 5.0, 7.0 |" in text and "**0.60**" in text
    assert "| 0.80 / 0.90, 0.80 / 0.90 |" in text
    assert "load average 2.50 at the start, 3.00 at the end" in text
    assert "| pair contacts | 10 | 11 |" in text
    (pd_row,) = [s for s in text.splitlines() if s.startswith("| 1 | pdem |")]
    assert "| 25.0 % |" in pd_row and pd_row.endswith("| 50.0 % | 3.0 |")
    (lm_row,) = [s for s in text.splitlines() if s.startswith("| 1 | LAMMPS |")]
    assert "Pair 60.0 %" in lm_row and lm_row.endswith(" 4.0 |")
    md = tmp_path / "BENCHMARKS.md"
    md.write_text("# b\n\n<!-- bench:scene:begin -->\nkeep\n<!-- bench:scene:end -->\n")
    monkeypatch.setattr(report, "BENCHMARKS_MD", md)
    scene_lammps.update_lammps_section(text)
    scene_lammps.update_lammps_section(text.replace("**0.60**", "**0.61**"))
    out = md.read_text()
    assert out.count(scene_lammps.LAMMPS_HEADING) == 1 and "**0.61**" in out
    assert "**0.60**" not in out and "keep" in out


def _write_initial(scene, path):
    """pdem's initial particles as ``pdem export`` writes them (pdem.io.packing)."""
    from pdem.engine.generate import build_particles
    from pdem.io.packing import write_lammps_data
    p = build_particles(scene)
    r = p["radius"]
    write_lammps_data(path, {"id": p["gid"] + 1, "type": p["material"] + 1, "radius": r,
                             "density": np.full(len(r), 2500.0), "position": p["position"],
                             "velocity": p["velocity"], "omega": p["angular_velocity"]},
                      scene.domain.lo, scene.domain.hi, atom_types=1)
    return p


def test_check_initial_refuses_another_state(tmp_path):
    scene = load_scene("chute")
    data = tmp_path / "initial.data"
    _write_initial(scene, data)
    scene_lammps.check_initial(data, scene)
    text = data.read_text().replace("\n5 1 0.002 2500.0 ", "\n5 1 0.002 2500.0 1", 1)
    data.write_text(text)
    with pytest.raises(RuntimeError, match="not pdem's initial state"):
        scene_lammps.check_initial(data, scene)


@pytest.mark.skipif(shutil.which("lmp") is None, reason="LAMMPS (lmp) is not installed")
def test_lammps_runs_the_chute_input(tmp_path):
    """300 steps in LAMMPS from pdem's initial state: the layer (at least 0.48 mm above the
    base) falls freely, so after n steps v = n g dt exactly as velocity Verlet gives it, the
    frozen base has not moved, and nothing touches."""
    scene = load_scene("chute")
    data = tmp_path / "initial.data"
    p = _write_initial(scene, data)
    r = scene_lammps.lammps_scene_run(scene, data, 300, 1, tmp_path / "lmp", timeout=300)
    assert (r["atoms"], r["steps"]) == (2406, 300)
    t = 300 * DT
    assert r["final"]["layer"] == 2000
    assert r["final"]["mean_vx"] == pytest.approx(GRAVITY[0] * t, rel=1e-9)
    g2 = GRAVITY[0] ** 2 + GRAVITY[2] ** 2
    assert r["final"]["ke"] == pytest.approx(2000 * 0.5 * MASS * g2 * t * t, rel=1e-6)
    assert r["thermo_end"]["cns"] == 0 and r["thermo_end"]["vxl"] == pytest.approx(GRAVITY[0] * t)
    from bench.other_codes import read_dump
    d = read_dump(tmp_path / "lmp" / "final.dump")
    base = d["id"] <= 406
    assert np.array_equal(np.stack([d["x"], d["y"], d["z"]], 1)[base], p["position"][:406])
    assert not (tmp_path / "lmp" / "frames").exists()
