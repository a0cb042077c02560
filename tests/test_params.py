"""The calibration table against the reference paper's Tables 2 and 3 (Gemeli, Casarin & Trentin
2023; /work/shared/paper.md) and against the closed forms behind them.

Stiffnesses at the reference overlap delta = 3e-6 m (0.1 % of the 3 mm radius):
    Kn = 4/3 E* sqrt(R* delta),  Kt = 8 G* sqrt(R* delta),
    1/E* = sum (1 - nu^2)/E,  1/G* = sum (2 - nu)/G,  walls: R* = R, M* = m;
    t_Rayleigh = pi R / ((0.87 + 1.12 nu)/(1 + nu) sqrt(G / rho)).

Printed values (initial / reduction 1): Kn pp 1.79e7 / 1.79e6, Kt pp 2.34e7 / 2.34e6,
Kn pw 7.96e6 / 7.96e5, Kt pw 1.02e7 / 1.02e6, dt 1e-6 / 1e-5 s; our t_R 1.66e-6 / 5.24e-6 s.

Note on Kt: from the paper's own Table 1 (G = 154 GPa, 28 GPa) the formulas give
Kt pp = 2.3346e7 and Kt pw = 1.0257e7, which print as 2.33e7 and 1.03e7: the paper's 2.34e7 and
1.02e7 lie just across the rounding boundaries (0.2 % and 0.6 % away; e.g. Kt pp = 2.34e7 follows
from G = E / (2 (1 + nu)) = 154.5 GPa). The Kt entries are therefore checked against the printed
values to 0.6 % and against the closed form exactly; Kn, t_R and dt to the printed digits.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from pdem.engine.generate import build_particles
from pdem.analysis.params import calibration_table
from pdem.scene import load_scene

R = 0.003
DELTA = 1e-3 * R
ALUMINA = {"rho": 4000.0, "E": 380e9, "G": 154e9, "nu": 0.23}
GLASS = {"rho": 2500.0, "E": 70e9, "G": 28e9, "nu": 0.25}

PAPER = {
    # scene: (Kn pp, Kt pp, Kn pw, Kt pw, dt, t_R, dt / t_R, reduction)
    "sandpile-full": (1.79e7, 2.34e7, 7.96e6, 1.02e7, 1e-6, 1.66e-6, 0.60, 1.0),
    "sandpile": (1.79e6, 2.34e6, 7.96e5, 1.02e6, 1e-5, 5.24e-6, 1.91, 10.0),
}
# the embedded sandpile runs at half the paper's step (it is unstable at 1e-5 s, see the scene
# file); the paper's Table 3 is printed with --dt 1e-5
PAPER_DT = {
    "sandpile-full": None,
    "sandpile": 1e-5,
}


def sig3(x):
    """x rounded to 3 significant figures."""
    return float(f"{x:.2e}")


def sig(x, n):
    return float(f"{x:.{n - 1}e}")


def closed_form(reduction):
    a = {k: (v / reduction if k in ("E", "G") else v) for k, v in ALUMINA.items()}
    w = {k: (v / reduction if k in ("E", "G") else v) for k, v in GLASS.items()}
    E_pp = 1.0 / (2 * (1 - a["nu"] ** 2) / a["E"])
    G_pp = 1.0 / (2 * (2 - a["nu"]) / a["G"])
    E_pw = 1.0 / ((1 - a["nu"] ** 2) / a["E"] + (1 - w["nu"] ** 2) / w["E"])
    G_pw = 1.0 / ((2 - a["nu"]) / a["G"] + (2 - w["nu"]) / w["G"])
    m = 4.0 / 3.0 * math.pi * R ** 3 * a["rho"]
    v_r = (0.87 + 1.12 * a["nu"]) / (1 + a["nu"]) * math.sqrt(a["G"] / a["rho"])
    return {
        "Kn_pp": 4.0 / 3.0 * E_pp * math.sqrt(R / 2 * DELTA),
        "Kt_pp": 8.0 * G_pp * math.sqrt(R / 2 * DELTA),
        "Kn_pw": 4.0 / 3.0 * E_pw * math.sqrt(R * DELTA),
        "Kt_pw": 8.0 * G_pw * math.sqrt(R * DELTA),
        "M_pp": m / 2, "M_pw": m, "E_pp": E_pp, "G_pp": G_pp, "E_pw": E_pw, "G_pw": G_pw,
        "t_R": math.pi * R / v_r,
    }


@pytest.fixture(scope="module", params=list(PAPER))
def table(request):
    scene = load_scene(request.param)
    return request.param, calibration_table(scene, build_particles(scene),
                                            reference_overlap_ratio=1e-3,
                                            override_dt=PAPER_DT[request.param])


def _pairs(tab):
    pp = [r for r in tab["pairs"] if r["pair"] == "particle-particle"]
    pw = [r for r in tab["pairs"] if r["pair"] == "particle-wall"]
    assert len(pp) == 1 and len(pw) == 1
    return pp[0], pw[0]


def test_normal_stiffness_matches_paper_tables(table):
    name, tab = table
    kn_pp, _, kn_pw, _, *_ = PAPER[name]
    pp, pw = _pairs(tab)
    assert sig3(pp["Kn"]) == kn_pp
    assert sig3(pw["Kn"]) == kn_pw
    assert pp["reference_overlap"] == pytest.approx(DELTA, rel=1e-12)
    assert pw["reference_overlap"] == pytest.approx(DELTA, rel=1e-12)


def test_tangential_stiffness_matches_paper_tables(table):
    name, tab = table
    _, kt_pp, _, kt_pw, *_ = PAPER[name]
    pp, pw = _pairs(tab)
    assert pp["Kt"] == pytest.approx(kt_pp, rel=6e-3)
    assert pw["Kt"] == pytest.approx(kt_pw, rel=6e-3)
    # the Kt / Kn ratio of the tables, which does not depend on the rounding of G
    assert pp["Kt"] / pp["Kn"] == pytest.approx(kt_pp / PAPER[name][0], rel=1e-2)


def test_table_equals_closed_forms(table):
    name, tab = table
    ref = closed_form(PAPER[name][7])
    pp, pw = _pairs(tab)
    for key, row in (("pp", pp), ("pw", pw)):
        assert row["Kn"] == pytest.approx(ref[f"Kn_{key}"], rel=1e-12)
        assert row["Kt"] == pytest.approx(ref[f"Kt_{key}"], rel=1e-12)
        assert row["E_eff"] == pytest.approx(ref[f"E_{key}"], rel=1e-12)
        assert row["G_eff"] == pytest.approx(ref[f"G_{key}"], rel=1e-12)
        assert row["M_eff"] == pytest.approx(ref[f"M_{key}"], rel=1e-12)
        # damping coefficients from the damping ratio (paper Eq. 6-7)
        assert row["Nn"] == pytest.approx(2 * row["damping_ratio"] * math.sqrt(row["Kn"] * row["M_eff"]),
                                          rel=1e-12)
        assert row["friction"] == 0.092
        assert row["restitution"] == 0.98
    assert pp["R_eff"] == pytest.approx(R / 2, rel=1e-12)
    assert pw["R_eff"] == pytest.approx(R, rel=1e-12)
    assert tab["time_step"]["rayleigh"] == pytest.approx(ref["t_R"], rel=1e-12)


def test_time_step_and_rayleigh_ratio_match_paper(table):
    name, tab = table
    *_, dt, t_r, ratio, reduction = PAPER[name]
    ts = tab["time_step"]
    assert ts["dt"] == dt
    assert ts["auto"] is False
    assert sig3(ts["rayleigh"]) == t_r
    assert sig(ts["ratios"]["rayleigh"], 2 if ratio < 1 else 3) == ratio
    assert tab["contact"]["stiffness_reduction"] == reduction
    # dt grows as sqrt(E) only: 10x in E buys sqrt(10) in t_R
    assert ts["rayleigh"] == pytest.approx(closed_form(1.0)["t_R"] * math.sqrt(reduction), rel=1e-12)


def test_rayleigh_warning_only_for_the_reduced_case(table):
    name, tab = table
    warnings = tab["time_step"]["warnings"]
    rayleigh = [w for w in warnings if "Rayleigh" in w]
    if name == "sandpile":
        assert rayleigh, warnings
        assert "1.91" in rayleigh[0]
    else:
        assert not rayleigh


def test_stiffness_scales_with_the_reduction():
    full, red = (calibration_table(s, build_particles(s)) for s in
                 (load_scene("sandpile-full"), load_scene("sandpile")))
    for a, b in zip(full["pairs"], red["pairs"]):
        assert a["Kn"] / b["Kn"] == pytest.approx(10.0, rel=1e-12)
        assert a["Kt"] / b["Kt"] == pytest.approx(10.0, rel=1e-12)


def test_reference_overlap_scaling():
    """Hertz and Mindlin stiffness grow as sqrt(delta)."""
    scene = load_scene("sandpile")
    parts = build_particles(scene)
    a = calibration_table(scene, parts, reference_overlap_ratio=1e-3)
    b = calibration_table(scene, parts, reference_overlap_ratio=4e-3)
    for ra, rb in zip(a["pairs"], b["pairs"]):
        assert rb["Kn"] / ra["Kn"] == pytest.approx(2.0, rel=1e-12)
        assert rb["Kt"] / ra["Kt"] == pytest.approx(2.0, rel=1e-12)


def test_cli_params_json(tmp_path):
    out = subprocess.run([sys.executable, "-m", "pdem", "params", "sandpile", "--json", "--dt", "1e-5"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    tab = json.loads(out.stdout)
    pp, pw = _pairs(tab)
    assert sig3(pp["Kn"]) == 1.79e6
    assert sig3(pw["Kn"]) == 7.96e5
    assert pp["Kt"] == pytest.approx(2.34e6, rel=6e-3)
    assert pw["Kt"] == pytest.approx(1.02e6, rel=6e-3)
    ts = tab["time_step"]
    assert ts["dt"] == 1e-5
    assert sig3(ts["rayleigh"]) == 5.24e-6
    assert sig3(ts["ratios"]["rayleigh"]) == 1.91
    assert any("Rayleigh" in w for w in ts["warnings"])


def test_cli_params_text_table(tmp_path):
    out = subprocess.run([sys.executable, "-m", "pdem", "params", "sandpile-full"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "1.794e+07" in out.stdout and "7.963e+06" in out.stdout
    assert "1.657e-06" in out.stdout
    assert "warning" not in out.stdout.lower()
