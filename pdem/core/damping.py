"""Normal damping from the coefficient of restitution.

All damping sub-models share one force law (paper Eq. 6),

    Fn = max(0, Kn delta_n - Nn v_n),      Nn = 2 zeta sqrt(Kn M*),

where Kn is the secant stiffness of the normal sub-model (hertz: 4/3 E* sqrt(R* delta_n);
linear: constant) and v_n the normal relative velocity (negative while approaching). The
sub-models differ only in the damping ratio ``zeta`` they derive from the restitution ``e``:

``paper``
    zeta = -ln e / sqrt(pi^2 + ln^2 e) (paper Eq. 8 with its pi misprint corrected to pi^2). This is
    the damping ratio of a *linear, unclipped* oscillator. For Hertz it under-damps: with
    Kn ~ delta^(1/2) the law above is the Antypov & Elliott (2011, EPL 94:50004) form
    c = alpha sqrt(M* k_H) delta^(1/4) with alpha = 2 zeta, whereas the exact unclipped value is
    alpha = sqrt(5) zeta_lin; the measured restitution is therefore too high (see
    ``restitution_of_damping``; tests/test_physics_normal.py measures it in DEM impacts).
``restitution`` (default)
    zeta chosen so that the *measured* restitution of a binary collision, with the normal force
    clipped at zero (never attractive), equals the requested ``e``. Both the Hertz law above and
    the linear law are scale invariant (for Hertz: delta -> s delta, t -> s^(-1/4) t leaves the
    equation unchanged), so e depends on zeta alone, not on impact speed, masses or moduli. We
    integrate the dimensionless collision once per requested e and invert by bisection. Clipping
    ends the contact before delta returns to 0 (the particles separate while still overlapping),
    which is why the clipped restitution exceeds the unclipped one at the same damping
    (Schwager & Poeschel 2007, Phys. Rev. E 75:051304); the inversion absorbs that.
``none``
    zeta = 0 (elastic).

Dimensionless collision (M* = 1, stiffness constant 1, approach speed 1; x = delta):
    hertz:  x'' = -max(0, x^(3/2) + 2 zeta x^(1/4) x')
    linear: x'' = -max(0, x + 2 zeta x')
The contact starts at x = 0, x' = 1 and ends when x returns to 0 (e = -x'_end); if the clipped
force keeps x' >= 0 forever (over-damped), e = 0.
"""
from __future__ import annotations

import math
from functools import lru_cache

from numba import njit

NORMAL_MODELS = ("hertz", "linear")
MIN_RESTITUTION = 1e-3   # smallest e that damping_ratio_for_restitution inverts reliably
DAMPING_MODELS = ("restitution", "paper", "none")


def linear_damping_ratio(e: float) -> float:
    """zeta = -ln e / sqrt(pi^2 + ln^2 e): damping ratio of a linear oscillator of restitution e
    (paper Eq. 8, misprint corrected; e.g. Tsuji, Tanaka & Ishida 1992). e = 0 gives 1."""
    if e <= 0.0:
        return 1.0
    if e >= 1.0:
        return 0.0
    le = math.log(e)
    return -le / math.sqrt(math.pi ** 2 + le * le)


@njit(cache=True)
def _rhs(x, v, zeta, hertz):
    """Clipped dimensionless normal acceleration x'' (see module docstring)."""
    if x < 0.0:
        return 0.0
    if hertz:
        f = x * math.sqrt(x) + 2.0 * zeta * math.sqrt(math.sqrt(x)) * v
    else:
        f = x + 2.0 * zeta * v
    if f < 0.0:
        f = 0.0
    return -f


@njit(cache=True)
def dimensionless_restitution(zeta, hertz, h):
    """Restitution of the clipped dimensionless collision, integrated with classical RK4 at step h.

    Returns -x'(t_end) where x(t_end) = 0 (end located by linear interpolation of the last step).
    """
    x = 0.0
    v = 1.0
    t = 0.0
    t_max = 200.0
    while t < t_max:
        k1x = v
        k1v = _rhs(x, v, zeta, hertz)
        k2x = v + 0.5 * h * k1v
        k2v = _rhs(x + 0.5 * h * k1x, v + 0.5 * h * k1v, zeta, hertz)
        k3x = v + 0.5 * h * k2v
        k3v = _rhs(x + 0.5 * h * k2x, v + 0.5 * h * k2v, zeta, hertz)
        k4x = v + h * k3v
        k4v = _rhs(x + h * k3x, v + h * k3v, zeta, hertz)
        xn = x + h / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
        vn = v + h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
        t += h
        if xn <= 0.0 and t > h:
            # separation inside this step: the force there is small or zero, so v is nearly
            # constant; interpolate linearly in x for the crossing
            s = x / (x - xn)
            return -(v + s * (vn - v))
        if vn >= 0.0 and _rhs(xn, vn, zeta, hertz) == 0.0:
            # over-damped and force-free while still approaching or at rest: never separates
            if vn == 0.0:
                return 0.0
        x = xn
        v = vn
    return 0.0


@lru_cache(maxsize=None)
def restitution_of_damping(zeta: float, normal: str, h: float = 2e-4) -> float:
    """Measured restitution [-] of the clipped binary collision for damping ratio zeta.

    Exact up to RK4 error (relative error about 1e-6 or better at the default step for zeta <= 5;
    the Hertz law's x^(1/4) damping term limits RK4 near x = 0)."""
    if normal not in NORMAL_MODELS:
        raise ValueError(f"normal model {normal!r} not in {NORMAL_MODELS}")
    if zeta == 0.0:
        return 1.0
    return float(dimensionless_restitution(float(zeta), normal == "hertz", h))


@lru_cache(maxsize=None)
def damping_ratio_for_restitution(e: float, normal: str) -> float:
    """zeta [-] for which the clipped collision's measured restitution equals e (bisection on
    ``restitution_of_damping``, which decreases monotonically with zeta).

    Raises ValueError for e outside [0, 1]. e = 1 gives 0. e below the smallest restitution the
    clipped law can produce (it never reaches exactly 0) raises ValueError.
    """
    if not 0.0 <= e <= 1.0:
        raise ValueError(f"restitution {e} outside [0, 1]")
    if e == 1.0:
        return 0.0
    if e < MIN_RESTITUTION:
        # below this the inversion meets the integration horizon of the over-damped collision
        raise ValueError(f"restitution {e} is below {MIN_RESTITUTION}, the smallest value the "
                         f"clipped {normal} damping law is inverted for")
    lo, hi = 0.0, 1.0
    while restitution_of_damping(hi, normal) > e:
        lo, hi = hi, hi * 2.0
        if hi > 1e4:
            raise ValueError(
                f"restitution {e} is below what the clipped {normal} damping law can produce")
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if restitution_of_damping(mid, normal) > e:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-12 * max(hi, 1e-12):
            break
    return 0.5 * (lo + hi)


def damping_ratio(model: str, normal: str, e: float) -> float:
    """The damping ratio zeta of damping sub-model ``model`` for restitution e."""
    if model == "none":
        return 0.0
    if model == "paper":
        return linear_damping_ratio(e)
    if model == "restitution":
        return damping_ratio_for_restitution(e, normal)
    raise ValueError(f"damping model {model!r} not in {DAMPING_MODELS}")

