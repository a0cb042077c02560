"""Angle of repose (pdem.analysis.pile): synthetic piles of known angle, in a lattice or random packing
under a known free surface, with noise, two-sided and against a wall; flat beds; errors."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pdem.analysis.pile import angle_of_repose, free_surface, write_pile_json

R = 0.003          # sphere radius [m] (the sandpile's 6 mm spheres)
D = 2 * R
THICKNESS = 0.03   # quasi-2D box, 5 diameters


def packing(kind, length, height, rng, noise=0.2):
    """Sphere centres filling [0, length] x [0, THICKNESS] x [0, height + D].

    ``lattice``: hexagonal layers (every other layer shifted by R) with Gaussian noise of
    ``noise`` x R on each coordinate; ``random``: uniform random centres (a random loose
    packing as far as the surface is concerned: overlaps do not matter here)."""
    if kind == "lattice":
        xs = np.arange(R, length, D)
        ys = np.arange(R, THICKNESS, D)
        zs = np.arange(R, height + D, D * math.sqrt(3) / 2)
        X, Y, Z = np.meshgrid(xs, ys, zs, indexing="ij")
        layer = np.round((Z - R) / (D * math.sqrt(3) / 2)).astype(int)
        X = X + (layer % 2) * R
        P = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
        return P + rng.normal(0.0, noise * R, P.shape)
    n = int(1.1 * length * THICKNESS * (height + D) / (4 / 3 * math.pi * R ** 3))
    return rng.uniform([R, R, R], [length - R, THICKNESS - R, height + D], (n, 3))


def under(P, surface_z):
    """Keep the spheres lying wholly below the surface z = surface_z(x)."""
    keep = P[:, 2] + R <= surface_z(P[:, 0])
    return P[keep], np.full(int(keep.sum()), R)


def triangular_pile(angle, kind, seed, height=0.15, length=0.6, apex=None, noise=0.2):
    rng = np.random.default_rng(seed)
    apex = length / 2 if apex is None else apex
    t = math.tan(math.radians(angle))
    P = packing(kind, length, height, rng, noise)
    return under(P, lambda x: height - np.abs(x - apex) * t)


def wall_pile(angle, kind, seed, height=0.18, length=0.6, noise=0.2):
    """One-sided pile leaning on a wall at x = 0: highest at the wall, one flank to the right."""
    rng = np.random.default_rng(seed)
    t = math.tan(math.radians(angle))
    P = packing(kind, length, height, rng, noise)
    return under(P, lambda x: height - x * t)


CASES = [(a, kind, seed) for a in (20, 30, 35) for kind in ("lattice", "random") for seed in (0, 1, 2)]


@pytest.mark.parametrize("angle,kind,seed", CASES)
def test_a_pile_as_low_as_the_sandpiles_is_recovered_within_one_and_a_quarter_degrees(angle, kind, seed):
    """0.1 m high, about the sandpile's left heap: fewer fitted columns, so a looser bound
    (the largest flank error over these 18 piles is 1.07 degrees)."""
    P, r = triangular_pile(angle, kind, seed, height=0.1)
    m = angle_of_repose(P, r, long_axis=0, up_axis=2)
    assert abs(m.left_angle_deg - angle) < 1.25, m.left_angle_deg
    assert abs(m.right_angle_deg - angle) < 1.25, m.right_angle_deg


@pytest.mark.parametrize("angle,kind,seed", CASES)
def test_triangular_pile_angle_is_recovered_within_one_degree(angle, kind, seed):
    P, r = triangular_pile(angle, kind, seed)
    m = angle_of_repose(P, r, long_axis=0, up_axis=2)
    assert m.left_angle_deg is not None and m.right_angle_deg is not None
    assert abs(m.left_angle_deg - angle) < 1.0, m.left_angle_deg
    assert abs(m.right_angle_deg - angle) < 1.0, m.right_angle_deg
    assert abs(m.mean_angle_deg - angle) < 1.0
    assert m.mean_angle_deg == pytest.approx((m.left_angle_deg + m.right_angle_deg) / 2)
    # the peak is found at the apex (within two columns) and just under the apex height
    assert abs(m.peak_position - 0.3) < 2 * m.column_width
    assert 0.15 - 2 * D < m.peak_height <= 0.15
    assert m.column_width == pytest.approx(2 * D)
    # the fitted points come from the 15-85 % band only, so never from crest or toe
    for f in (m.left, m.right):
        lo, hi = f.height_band
        assert np.all((f.points[:, 1] >= lo) & (f.points[:, 1] <= hi))
        assert f.toe_height < lo < hi < m.peak_height
        assert len(f.points) >= 8
        assert f.residuals.shape == (len(f.points),)
        assert f.rms_residual < D          # points lie on a line to within a diameter
        assert 0 < f.angle_stderr_deg < 1.0
    assert m.left.slope > 0 > m.right.slope
    assert m.notes == []


@pytest.mark.parametrize("angle,kind,seed", CASES)
def test_pile_against_a_wall_gives_one_flank(angle, kind, seed):
    P, r = wall_pile(angle, kind, seed)
    m = angle_of_repose(P, r, 0, 2)
    assert m.left_angle_deg is None and m.left is None
    assert abs(m.right_angle_deg - angle) < 1.0, m.right_angle_deg
    assert m.mean_angle_deg == m.right_angle_deg
    assert m.peak_position < 2 * m.column_width
    assert len(m.notes) == 1 and "left flank" in m.notes[0] and "one-sided" in m.notes[0]
    # mirrored: the pile leans on a wall at the right end, so the right flank is missing
    Q = P.copy()
    Q[:, 0] = 0.6 - Q[:, 0]
    mm = angle_of_repose(Q, r, 0, 2)
    assert mm.right_angle_deg is None and abs(mm.left_angle_deg - angle) < 1.0


def shoulder_pile(angle, kind, seed, height=0.12, length=0.35, apex=0.12, step=0.0):
    """A peak under a feed away from the wall at x = 0: the gap between wall and apex is
    filled level (``step`` lower at the wall), one real flank to the right."""
    rng = np.random.default_rng(seed)
    t = math.tan(math.radians(angle))
    P = packing(kind, length, height, rng)
    return under(P, lambda x: np.where(x < apex, height - step * (apex - x) / apex,
                                       height - (x - apex) * t))


@pytest.mark.parametrize("kind,seed", [("random", 0), ("random", 1), ("random", 2), ("random", 3)])
def test_a_level_shoulder_beside_the_peak_is_not_a_flank(kind, seed):
    """The sandpile at friction 0.46 put its peak under the feed, 7 cm from the wall, and the
    gap filled level: the old measure fitted that 3 mm rise as a 2-degree left flank and
    averaged it with the 27-degree right one. The shoulder is dropped, with a note. (Random
    packings: a lattice's level fill is so even that fewer than 3 of its points fall in the
    band, and the old measure already refused it.)"""
    P, r = shoulder_pile(27, kind, seed, step=0.5 * R)
    m = angle_of_repose(P, r, 0, 2)
    assert m.left is None and m.left_angle_deg is None
    assert abs(m.right_angle_deg - 27) < 1.25, m.right_angle_deg
    assert m.mean_angle_deg == m.right_angle_deg
    assert len(m.notes) == 1 and "left flank" in m.notes[0] and "shoulder" in m.notes[0]
    # without the rule the shoulder is fitted and pulls the mean far below the pile's angle
    old = angle_of_repose(P, r, 0, 2, min_flank_height=0.0)
    assert old.left_angle_deg is not None and abs(old.left_angle_deg) < 5
    assert old.mean_angle_deg < 20


def test_a_left_slope_of_three_diameters_is_still_a_flank():
    """A rise above min_flank_height (here 3 d to the wall over 12 cm: 8.5 degrees) is a slope."""
    P, r = shoulder_pile(27, "lattice", 0, step=3 * D)
    m = angle_of_repose(P, r, 0, 2)
    assert m.left is not None
    expected = math.degrees(math.atan(3 * D / 0.12))
    assert abs(m.left_angle_deg - expected) < 2.0, (m.left_angle_deg, expected)
    # the rule is a length: asking for more than the rise drops it
    high = angle_of_repose(P, r, 0, 2, min_flank_height=4 * D)
    assert high.left is None and "shoulder" in high.notes[0]


def test_other_axes_and_a_rounded_crest_and_spread_toe():
    """Long axis y, up axis x; the crest is rounded (parabola over the top 25 %) and a thin
    spread layer (one diameter deep) runs out beyond the toe: the 15-85 % band ignores both."""
    rng = np.random.default_rng(5)
    angle, height = 32.0, 0.15
    t = math.tan(math.radians(angle))
    half = height / t
    cap = 0.25 * height / t          # crest region half-width

    def surface(x):
        s = np.abs(x - 0.45)
        z = height - s * t
        # rounded crest: a parabola tangent to both flanks at s = cap
        crest = height - cap * t / 2 - t * s ** 2 / (2 * cap)
        z = np.where(s < cap, crest, z)
        return np.maximum(z, np.where(s < half + 0.12, 1.5 * D, 0.0))

    P = packing("lattice", 0.9, height, rng, noise=0.3)
    P, r = under(P, surface)
    Q = P[:, [2, 0, 1]]               # x -> index 1 (long), z -> index 0 (up)
    m = angle_of_repose(Q, r, long_axis=1, up_axis=0)
    assert abs(m.left_angle_deg - angle) < 1.0, m.left_angle_deg
    assert abs(m.right_angle_deg - angle) < 1.0, m.right_angle_deg


def test_noise_on_the_surface_particles():
    """Extra spheres sitting loosely on the flanks (rattlers) and a larger lattice noise."""
    rng = np.random.default_rng(11)
    P, r = triangular_pile(30, "lattice", 3, noise=0.5)
    surf, w = free_surface(P, r, 0, 2)
    extra = surf[rng.choice(len(surf), 6, replace=False)]
    loose = np.stack([extra[:, 0], np.full(6, 0.015), extra[:, 1] + R * rng.uniform(0, 1, 6)], 1)
    m = angle_of_repose(np.vstack([P, loose]), np.concatenate([r, np.full(6, R)]), 0, 2)
    assert abs(m.left_angle_deg - 30) < 1.5 and abs(m.right_angle_deg - 30) < 1.5


@pytest.mark.parametrize("kind,seed", [("lattice", 0), ("lattice", 1), ("random", 0), ("random", 1)])
def test_flat_bed_gives_an_angle_near_zero(kind, seed):
    rng = np.random.default_rng(seed)
    P = packing(kind, 0.3, 0.05, rng, noise=0.3)
    P, r = under(P, lambda x: np.full_like(x, 0.05))
    m = angle_of_repose(P, r, 0, 2)
    fitted = [a for a in (m.left_angle_deg, m.right_angle_deg) if a is not None]
    assert fitted, m.notes
    for a in fitted:
        assert abs(a) < 2.0, a
    assert abs(m.mean_angle_deg) < 2.0
    assert any("flat bed" in n for n in m.notes), m.notes


def test_bounds_and_exclude_select_one_compartment():
    """Two piles side by side (a box with a baffle): bounds picks one, exclude drops the other."""
    P1, r1 = triangular_pile(25, "lattice", 0)
    P2, r2 = triangular_pile(35, "lattice", 1)
    P2 = P2 + [0.6, 0.0, 0.0]
    P, r = np.vstack([P1, P2]), np.concatenate([r1, r2])
    a = angle_of_repose(P, r, 0, 2, bounds=(0.0, 0.6))
    b = angle_of_repose(P, r, 0, 2, bounds=(0.6, 1.2))
    c = angle_of_repose(P, r, 0, 2, exclude=[(0.6, 2.0)])
    assert abs(a.mean_angle_deg - 25) < 1.0 and abs(b.mean_angle_deg - 35) < 1.0
    assert c.mean_angle_deg == pytest.approx(a.mean_angle_deg, abs=0.3)
    assert c.n_particles == a.n_particles - int(np.sum(P[:, 0] == 0.6))


def test_too_few_particles_or_columns_raise_a_clear_error():
    P = np.array([[0.01, 0.01, 0.003], [0.02, 0.01, 0.003]])
    with pytest.raises(ValueError, match="too few particles.*2 in the measured range"):
        angle_of_repose(P, np.full(2, R), 0, 2)
    # enough particles but all in two columns
    rng = np.random.default_rng(0)
    Q = rng.uniform([0, 0, 0], [0.02, 0.03, 0.05], (50, 3))
    with pytest.raises(ValueError, match="too few surface columns"):
        angle_of_repose(Q, np.full(50, R), 0, 2)
    # nothing in the range
    with pytest.raises(ValueError, match="too few particles"):
        angle_of_repose(Q, np.full(50, R), 0, 2, bounds=(1.0, 2.0))
    # a pile that is a single spike: no flank has 3 points in its band
    xs = np.arange(12) * 0.012 + 0.006            # one sphere per column centre
    zs = np.where(np.arange(12) == 6, 0.2, 0.01)
    S = np.stack([xs, np.full(12, 0.01), zs], 1)
    with pytest.raises(ValueError, match="either flank.*left flank: only 0 surface point"):
        angle_of_repose(S, np.full(12, R), 0, 2, bounds=(0.0, 0.144))


def test_bad_arguments():
    P, r = triangular_pile(30, "lattice", 0)
    with pytest.raises(ValueError, match="must differ"):
        angle_of_repose(P, r, 2, 2)
    with pytest.raises(ValueError, match="shape"):
        angle_of_repose(P[:, :2], r, 0, 2)
    with pytest.raises(ValueError, match="radii"):
        angle_of_repose(P, r[:-1], 0, 2)
    with pytest.raises(ValueError, match="column_width"):
        angle_of_repose(P, r, 0, 2, column_width=-1.0)
    with pytest.raises(ValueError, match="band"):
        angle_of_repose(P, r, 0, 2, lower=0.9, upper=0.5)
    for bad in (-1.0, float("nan")):
        with pytest.raises(ValueError, match="min_flank_height"):
            angle_of_repose(P, r, 0, 2, min_flank_height=bad)


def test_json_round_trip(tmp_path):
    P, r = wall_pile(30, "random", 0)
    m = angle_of_repose(P, r, 0, 2)
    path = write_pile_json(tmp_path / "sub" / "pile.json", m)
    d = json.loads(path.read_text())
    assert d["left_angle_deg"] is None and d["left"] is None
    assert d["right_angle_deg"] == pytest.approx(m.right_angle_deg)
    assert d["mean_angle_deg"] == pytest.approx(m.mean_angle_deg)
    assert d["right"]["n_points"] == len(m.right.points) == len(d["right"]["points"])
    assert len(d["right"]["residuals"]) == d["right"]["n_points"]
    assert d["peak_position"] == pytest.approx(m.peak_position)
    assert len(d["surface"]) == len(m.surface)
    assert d["notes"] == m.notes and "method" in d
