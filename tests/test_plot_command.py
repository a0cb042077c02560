"""``python -m pdem plot DIR [DIR ...] [--out PNG] [--labels ...]`` redraws kinetic_energy.png
and overlays several runs (one colour per run)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pdem.io import DiagnosticsLog
from pdem.engine.state import DIAGNOSTIC_COLUMNS


def pdem(*args, cwd):
    return subprocess.run([sys.executable, "-m", "pdem", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=180)


def fake_run(folder: Path, scale: float) -> Path:
    with DiagnosticsLog(folder / "diagnostics.csv", DIAGNOSTIC_COLUMNS) as log:
        for k in range(50):
            t = k * 1e-3
            log.write_row({"step": k, "time": t, "particles": 10,
                           "max_kinetic_energy": scale * np.exp(-30 * t) + 1e-9,
                           "total_kinetic_energy": 10 * scale * np.exp(-30 * t)})
    return folder


def colour_pixels(png: Path, rgb) -> int:
    import matplotlib.image
    img = matplotlib.image.imread(str(png))[..., :3]
    return int(np.sum(np.all(np.abs(img - np.array(rgb) / 255.0) < 0.02, axis=-1)))


C0, C1 = (0x1F, 0x77, 0xB4), (0xFF, 0x7F, 0x0E)   # matplotlib's first two default colours


def test_plot_one_run_redraws_its_png(tmp_path):
    run = fake_run(tmp_path / "a", 1e-3)
    proc = pdem("plot", run, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    png = run / "kinetic_energy.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"wrote {png}" in proc.stdout
    assert colour_pixels(png, C0) > 200 and colour_pixels(png, C1) == 0


def test_plot_overlays_two_runs(tmp_path):
    a, b = fake_run(tmp_path / "a", 1e-3), fake_run(tmp_path / "b", 1e-5)
    proc = pdem("plot", a, b, "--out", "both.png", "--labels", "reduction 1", "initial",
                cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    png = tmp_path / "both.png"
    assert "2 run(s): reduction 1, initial" in proc.stdout
    assert colour_pixels(png, C0) > 200 and colour_pixels(png, C1) > 200
    # several runs without --out: ./kinetic_energy.png, labelled by folder name
    proc = pdem("plot", a, b / "diagnostics.csv", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "kinetic_energy.png").exists() and "a, b" in proc.stdout


def test_plot_of_a_real_run_and_its_continuation(tmp_path):
    """Plot straight from `pdem run` folders (the run itself also writes its PNG)."""
    for name, steps in (("r1", 30), ("r2", 60)):
        proc = pdem("run", "two-spheres", "--steps", steps, "--out", name, "--no-frames",
                    cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        assert (tmp_path / name / "kinetic_energy.png").exists()
    proc = pdem("plot", "r1", "r2", "--out", "cmp.png", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert colour_pixels(tmp_path / "cmp.png", C1) > 50


@pytest.mark.parametrize("args,needle", [
    (["nothere"], "nothere: no diagnostics.csv there"),
    (["a", "--labels", "x", "y"], "--labels: 2 label(s) for 1 run(s)"),
    (["a", "--out", "x.jpg"], "must be a .png file"),
])
def test_plot_bad_input_is_exit_2(tmp_path, args, needle):
    fake_run(tmp_path / "a", 1.0)
    proc = pdem("plot", *args, cwd=tmp_path)
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert needle in proc.stderr and "Traceback" not in proc.stderr


def test_plot_rejects_a_csv_that_is_not_a_diagnostics_log(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "diagnostics.csv").write_text("a,b\n1,2\n")
    proc = pdem("plot", "x", cwd=tmp_path)
    assert proc.returncode == 2 and "not a pdem diagnostics log" in proc.stderr
