"""Angle of repose of a settled pile of spheres, from particle positions and radii.

Method
------
1. **Free surface.** The particles are projected onto the plane spanned by the long axis (x)
   and the up axis (z); the other horizontal axis (the thickness of a quasi-2D box) is
   collapsed. The long axis is cut into columns of width ``column_width`` (default 2 x the
   mean particle diameter) starting at the smallest centre coordinate; in every non-empty
   column the particle with the highest top ``z + r`` is the surface particle, and the
   surface point is ``(x_i, z_i + r_i)`` of *that particle* (its own x, not the column
   centre, so that on a slope the points are not biased toward the uphill column edge).
2. **Peak.** The surface heights are smoothed with a running mean over three columns (to
   resist a single particle resting on top); the highest smoothed column is the peak. Its
   long-axis coordinate and smoothed height are reported.
3. **Flanks.** The left flank runs from the lowest smoothed column left of the peak (the
   toe) to the peak, the right flank likewise to the right. A flank's height range is
   ``H = h_peak - h_toe`` (smoothed heights). The crest is rounded and the toe spreads
   out, so only the surface points between ``lower`` (15 %) and ``upper`` (85 %) of that
   range, ``h_toe + lower H <= z <= h_toe + upper H``, are kept.
4. **Fit.** Each flank's kept points are fitted by ordinary least squares, ``z = a + b x``;
   the flank angle is ``atan(b)`` for the left flank and ``atan(-b)`` for the right flank, in
   degrees, so that a flank rising toward the peak has a positive angle (a negative value
   means the "flank" falls toward the peak: noise on a flat bed). Residuals and their RMS are
   reported. The mean angle is the mean of the flanks that could be fitted.
5. **Shoulders.** A flank whose height range ``H`` is under ``min_flank_height`` (default two
   mean diameters) while the other flank's is not is a shoulder, not a slope: the free surface
   is rough by about a radius, so the 15-85 % band of so low a range holds roughness, not the
   slope. It is reported as ``None`` with a note. This happens where the feed falls away from a
   wall and the gap between wall and peak fills up level (the sandpile at high friction: a
   3 mm "flank" of 2 degrees beside a 27-degree one, whose mean of 14.6 degrees was no angle of
   the pile). When both flanks are that low the bed is flat and both are fitted (near 0).

Assumptions
-----------
* The pile is (quasi-)two-dimensional along the long axis: its cross-section does not vary
  much across the thickness, so the highest particle over the thickness is the surface.
* One pile (one peak) in the measured range; give ``bounds`` to restrict the range (e.g. one
  compartment of a box with a baffle) and ``exclude`` to drop intervals (e.g. next to a wall
  where particles stack against the glass).
* The flanks are straight between 15 % and 85 % of their height; a pile still flowing, or
  particles still in the air, give a number that is not an angle of repose (the caller must
  check that the state is settled).

Failure modes
-------------
* **Flat bed**: there is no real peak; the "flanks" are noise and both angles come out near
  0 degrees (a few degrees of noise at most), which is the right answer for a bed, not an error
  (a note says the bed is flat: both flanks are under ``min_flank_height``).
* **One-sided pile** (against a wall or baffle): the peak is at (or within a few columns of)
  the end of the range, so one side has fewer than ``min_flank_columns`` columns; that flank
  is reported as ``None`` with an explanation in ``notes``, and the mean angle is the other
  flank's angle.
* **Too few particles or columns** (fewer than ``min_particles`` particles, fewer than
  ``2 * min_flank_columns`` columns, or no flank with at least ``min_points`` points in its
  15-85 % band): :class:`ValueError` with the numbers.
* Precision: each flank is a line through a handful of points (a 35-degree flank 0.1 m high
  gives about 8 fitted columns of 12 mm). On the 18 synthetic piles of tests/test_pile.py
  (20, 30 and 35 degrees, lattice and random packings, 3 seeds each) the largest flank error is
  1.07 degrees at 0.1 m high and 0.90 degrees at 0.15 m high (the tests assert 1.25 and 1.0);
  loose spheres on the surface raise it to 1.5. ``angle_stderr_deg`` of each flank reports the
  fit's own uncertainty.
* Column width: too narrow (below about one diameter) and some columns are empty or hold a
  particle that is not on the surface; too wide and a flank has few points. The default of two
  diameters resolves a 35-degree flank of height H with about ``H / (2 d tan 35)`` columns.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

__all__ = ["FlankFit", "PileMeasurement", "free_surface", "angle_of_repose", "write_pile_json"]


@dataclass
class FlankFit:
    """Least-squares fit of one flank: ``z = intercept + slope * x`` on ``points``."""
    side: str                      # "left" | "right"
    angle_deg: float               # rising toward the peak is positive
    slope: float                   # dz/dx of the fit (left flank > 0, right flank < 0)
    intercept: float               # m
    points: np.ndarray             # (k, 2) surface points (x, z) used in the fit [m]
    residuals: np.ndarray          # (k,) z - fit [m]
    rms_residual: float            # m
    slope_stderr: float            # standard error of the slope (nan when k < 3)
    angle_stderr_deg: float        # the same, as an angle
    height_band: tuple             # (z_lo, z_hi) [m] of the kept points
    toe_position: float            # long-axis coordinate of the toe column's surface point [m]
    toe_height: float              # smoothed surface height at the toe [m]
    n_columns: int                 # columns between toe and peak (inclusive)

    def to_dict(self) -> dict:
        return {
            "side": self.side, "angle_deg": self.angle_deg, "slope": self.slope,
            "intercept": self.intercept, "n_points": int(len(self.points)),
            "points": self.points.tolist(), "residuals": self.residuals.tolist(),
            "rms_residual": self.rms_residual, "slope_stderr": _num(self.slope_stderr),
            "angle_stderr_deg": _num(self.angle_stderr_deg),
            "height_band": [float(v) for v in self.height_band],
            "toe_position": self.toe_position, "toe_height": self.toe_height,
            "n_columns": self.n_columns,
        }


@dataclass
class PileMeasurement:
    """Result of :func:`angle_of_repose` (lengths in m, angles in degrees)."""
    left_angle_deg: Optional[float]
    right_angle_deg: Optional[float]
    mean_angle_deg: Optional[float]
    peak_position: float           # long-axis coordinate of the peak's surface point
    peak_height: float             # smoothed surface height at the peak
    left: Optional[FlankFit]
    right: Optional[FlankFit]
    surface: np.ndarray            # (m, 2) surface points (x, z), one per non-empty column
    column_width: float
    long_axis: int
    up_axis: int
    n_particles: int               # particles used (after bounds and exclusions)
    band: tuple = (0.15, 0.85)     # fraction of each flank's height range that is fitted
    notes: list = field(default_factory=list)

    def to_dict(self) -> dict:
        return {
            "left_angle_deg": self.left_angle_deg, "right_angle_deg": self.right_angle_deg,
            "mean_angle_deg": self.mean_angle_deg, "peak_position": self.peak_position,
            "peak_height": self.peak_height,
            "left": self.left.to_dict() if self.left is not None else None,
            "right": self.right.to_dict() if self.right is not None else None,
            "surface": self.surface.tolist(), "column_width": self.column_width,
            "long_axis": self.long_axis, "up_axis": self.up_axis,
            "n_particles": self.n_particles, "band": list(self.band), "notes": list(self.notes),
            "method": ("highest particle top per column along the long axis; peak = highest "
                       "3-column running mean; each flank fitted by least squares on the surface "
                       "points between the band fractions of its toe-to-peak height range"),
        }


def _num(x):
    x = float(x)
    return x if math.isfinite(x) else None


def _check_axes(long_axis: int, up_axis: int) -> None:
    for name, a in (("long_axis", long_axis), ("up_axis", up_axis)):
        if a not in (0, 1, 2):
            raise ValueError(f"{name} = {a!r}: must be 0, 1 or 2")
    if long_axis == up_axis:
        raise ValueError(f"long_axis and up_axis are both {long_axis}: they must differ")


def _select(positions, radii, long_axis, up_axis, bounds, exclude):
    pos = np.asarray(positions, dtype=float)
    rad = np.asarray(radii, dtype=float)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"positions must have shape (n, 3), got {pos.shape}")
    if rad.shape != (pos.shape[0],):
        raise ValueError(f"radii must have shape ({pos.shape[0]},), got {rad.shape}")
    _check_axes(long_axis, up_axis)
    ok = np.all(np.isfinite(pos), axis=1) & np.isfinite(rad) & (rad > 0)
    x = pos[:, long_axis]
    if bounds is not None:
        lo, hi = float(bounds[0]), float(bounds[1])
        if not lo < hi:
            raise ValueError(f"bounds = {bounds!r}: need lo < hi")
        ok &= (x >= lo) & (x <= hi)
    for iv in exclude or ():
        lo, hi = float(iv[0]), float(iv[1])
        ok &= ~((x >= lo) & (x <= hi))
    return x[ok], pos[ok, up_axis] + rad[ok], rad[ok]


def free_surface(positions, radii, long_axis: int, up_axis: int, *, column_width=None,
                 bounds: Optional[Sequence[float]] = None, exclude: Sequence = ()):
    """Surface points ``(x, z + r)`` of the highest particle top in each column (sorted by x).

    Returns ``(surface (m, 2), column_width)``; see the module docstring for the method."""
    x, top, rad = _select(positions, radii, long_axis, up_axis, bounds, exclude)
    if len(x) == 0:
        raise ValueError("no particles in the measured range")
    w = float(column_width) if column_width is not None else 4.0 * float(rad.mean())
    if not (math.isfinite(w) and w > 0):
        raise ValueError(f"column_width = {column_width!r}: must be a positive length")
    origin = float(bounds[0]) if bounds is not None else float(x.min())
    col = np.floor((x - origin) / w).astype(np.int64)
    order = np.lexsort((-top, col))          # by column, highest top first
    col_sorted = col[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = col_sorted[1:] != col_sorted[:-1]
    best = order[first]
    surface = np.stack([x[best], top[best]], axis=1)
    surface = surface[np.argsort(surface[:, 0], kind="stable")]
    return surface, w


def _fit(points: np.ndarray):
    xs, zs = points[:, 0], points[:, 1]
    xm = xs.mean()
    sxx = float(((xs - xm) ** 2).sum())
    if sxx <= 0.0:
        return None
    slope = float(((xs - xm) * (zs - zs.mean())).sum() / sxx)
    intercept = float(zs.mean() - slope * xm)
    res = zs - (intercept + slope * xs)
    k = len(xs)
    stderr = math.sqrt(float((res ** 2).sum()) / (k - 2) / sxx) if k > 2 else float("nan")
    return slope, intercept, res, stderr


def angle_of_repose(positions, radii, long_axis: int = 0, up_axis: int = 2, *,
                    column_width: Optional[float] = None,
                    exclude: Sequence = (),
                    bounds: Optional[Sequence[float]] = None,
                    lower: float = 0.15, upper: float = 0.85,
                    min_points: int = 3, min_flank_columns: int = 4,
                    min_particles: int = 10,
                    min_flank_height: Optional[float] = None) -> PileMeasurement:
    """Angle of repose of the pile formed by spheres at ``positions`` (n, 3) with ``radii`` (n,).

    ``long_axis``/``up_axis``: indices (0, 1, 2) of the horizontal axis along which the pile
    varies and of the vertical. ``column_width`` [m]: default 2 x the mean diameter.
    ``bounds=(lo, hi)``: only particles with ``lo <= x <= hi`` (e.g. one compartment).
    ``exclude``: intervals ``(lo, hi)`` along the long axis whose particles are ignored.
    ``lower``/``upper``: the fitted band of each flank's toe-to-peak height range.
    A flank needs ``min_flank_columns`` columns besides the peak and ``min_points`` points
    in its band, else it is ``None`` (explained in ``notes``); a flank lower than
    ``min_flank_height`` [m] (default 2 x the mean diameter) beside one that is not is a
    shoulder and also ``None``; if neither flank can be fitted,
    or there are fewer than ``min_particles`` particles or ``2 * min_flank_columns`` columns,
    :class:`ValueError` is raised. Method, assumptions and failure modes: module docstring.
    """
    if not 0.0 <= lower < upper <= 1.0:
        raise ValueError(f"band lower = {lower}, upper = {upper}: need 0 <= lower < upper <= 1")
    min_points = max(int(min_points), 2)
    min_flank_columns = max(int(min_flank_columns), 1)
    x, _, rad = _select(positions, radii, long_axis, up_axis, bounds, exclude)
    n = len(x)
    if n < min_particles:
        raise ValueError(f"too few particles to measure an angle of repose: {n} in the measured "
                         f"range (need at least {min_particles})")
    surface, w = free_surface(positions, radii, long_axis, up_axis, column_width=column_width,
                              bounds=bounds, exclude=exclude)
    m = len(surface)
    if m < 2 * min_flank_columns:
        raise ValueError(f"too few surface columns to measure an angle of repose: {m} non-empty "
                         f"columns of width {w:.4g} m (need at least {2 * min_flank_columns}); "
                         "use more particles or a narrower column_width")
    h = surface[:, 1]
    smooth = h.copy()
    if m >= 3:
        smooth[1:-1] = (h[:-2] + h[1:-1] + h[2:]) / 3.0
        smooth[0] = (h[0] + h[1]) / 2.0
        smooth[-1] = (h[-2] + h[-1]) / 2.0
    ipk = int(np.argmax(smooth))
    peak_x, peak_h = float(surface[ipk, 0]), float(smooth[ipk])
    notes: list = []
    if min_flank_height is None:
        min_flank_height = 4.0 * float(rad.mean())
    if not (math.isfinite(min_flank_height) and min_flank_height >= 0.0):
        raise ValueError(f"min_flank_height = {min_flank_height!r}: must be a length >= 0")
    sides = {"left": np.arange(0, ipk + 1), "right": np.arange(ipk, m)}

    def flank(side: str) -> Optional[FlankFit]:
        idx = sides[side]
        if len(idx) - 1 < min_flank_columns:
            notes.append(f"{side} flank: the peak (x = {peak_x:.4g} m) is {len(idx) - 1} column(s) "
                         f"from the {side} end of the measured range (need {min_flank_columns}): "
                         "a one-sided pile (against a wall or baffle) or a range cut at the peak; "
                         "no angle for this side")
            return None
        itoe = int(idx[np.argmin(smooth[idx])])
        lo_i, hi_i = sorted((itoe, ipk))
        seg = np.arange(lo_i, hi_i + 1)
        toe_h = float(smooth[itoe])
        height = peak_h - toe_h
        z_lo, z_hi = toe_h + lower * height, toe_h + upper * height
        keep = seg[(h[seg] >= z_lo) & (h[seg] <= z_hi)]
        if len(keep) < min_points:
            notes.append(f"{side} flank: only {len(keep)} surface point(s) between {lower:.0%} and "
                         f"{upper:.0%} of its height range ({toe_h:.4g} to {peak_h:.4g} m, "
                         f"{len(seg)} columns; need {min_points}); no angle for this side")
            return None
        pts = surface[keep]
        fitted = _fit(pts)
        if fitted is None:
            notes.append(f"{side} flank: all {len(pts)} points at the same x; no angle for this side")
            return None
        slope, intercept, res, stderr = fitted
        sign = 1.0 if side == "left" else -1.0
        angle = math.degrees(math.atan(sign * slope))
        ang_err = math.degrees(stderr / (1.0 + slope * slope)) if math.isfinite(stderr) else float("nan")
        return FlankFit(side=side, angle_deg=angle, slope=slope, intercept=intercept, points=pts,
                        residuals=res, rms_residual=float(np.sqrt(np.mean(res ** 2))),
                        slope_stderr=stderr, angle_stderr_deg=ang_err, height_band=(z_lo, z_hi),
                        toe_position=float(surface[itoe, 0]), toe_height=toe_h,
                        n_columns=len(seg))

    left, right = flank("left"), flank("right")
    fits = {"left": left, "right": right}
    slopes = [k for k, f in fits.items()
              if f is not None and peak_h - f.toe_height >= min_flank_height]
    for k, f in fits.items():
        if f is not None and slopes and k not in slopes:
            notes.append(f"{k} flank: rises only {peak_h - f.toe_height:.3g} m from its toe to "
                         f"the peak (x = {peak_x:.4g} m), under min_flank_height = "
                         f"{min_flank_height:.3g} m, while the other flank rises more: a shoulder "
                         "(e.g. the level fill between a wall and a peak under the feed), not a "
                         f"slope; its fit ({f.angle_deg:.3g} deg) is not an angle of the pile")
            fits[k] = None
    left, right = fits["left"], fits["right"]
    if not slopes and (left is not None or right is not None):
        notes.append(f"flat bed: no flank rises min_flank_height = {min_flank_height:.3g} m above "
                     "its toe; the angles are fits of the surface's roughness")
    if left is None and right is None:
        raise ValueError("too few surface points to fit either flank of the pile: "
                         + "; ".join(notes))
    angles = [f.angle_deg for f in (left, right) if f is not None]
    return PileMeasurement(
        left_angle_deg=left.angle_deg if left is not None else None,
        right_angle_deg=right.angle_deg if right is not None else None,
        mean_angle_deg=float(np.mean(angles)),
        peak_position=peak_x, peak_height=peak_h, left=left, right=right, surface=surface,
        column_width=w, long_axis=int(long_axis), up_axis=int(up_axis), n_particles=n,
        band=(float(lower), float(upper)), notes=notes)


def write_pile_json(path, measurement: PileMeasurement) -> Path:
    """Write ``measurement.to_dict()`` as indented JSON to ``path`` (parents created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(measurement.to_dict(), indent=2) + "\n")
    return path
