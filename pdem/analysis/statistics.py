"""Small-sample statistics for seed ensembles: Student t quantiles, confidence intervals, Welch's
difference of two means, a verdict, and the smallest difference an ensemble can detect.

No scipy: the Student t distribution function is written through the regularized incomplete
beta function,

    F(t; nu) = 1 - I_x(nu/2, 1/2) / 2,   x = nu / (nu + t^2),   t >= 0

(Abramowitz & Stegun 1964, Eq. 26.7.1 and 26.5.27), with I_x evaluated by its continued fraction
(A&S 26.5.8; the modified Lentz algorithm, Press et al., Numerical Recipes, 3rd ed., Sec. 6.4),
and the quantile found by bisection on F (monotone in t). Degrees of freedom need not be whole
numbers (Welch's are not).

Definitions (every interval two-sided):

* :func:`mean_ci`: mean, sample standard deviation s (divisor n - 1), SE = s / sqrt(n), and the
  95 % half-width t_{0.975, n-1} SE (Student t, df = n - 1). NaN values (a seed that measured
  nothing) are left out, so n counts the finite values.
* :func:`welch`: the difference of two means a - b, SE = sqrt(s_a^2 / n_a + s_b^2 / n_b), the
  Welch-Satterthwaite df = SE^4 / ((s_a^2/n_a)^2 / (n_a - 1) + (s_b^2/n_b)^2 / (n_b - 1)) and
  the half-width t_{0.975, df} SE (Welch 1947, Biometrika 34:28-35).
* :func:`verdict`: "indistinguishable at 95 %" when the interval diff +- half contains 0
  (|diff| <= half: a closed interval), else "differs by X +- Y <unit>".
* :func:`detectable_difference`: (t_{0.975, df} + t_{0.80, df}) SE, the true difference that a
  two-sided 5 % test detects with 80 % power for that SE (the usual normal-theory sample-size
  relation with t quantiles in place of z: e.g. Montgomery, Design and Analysis of Experiments,
  Sec. 2.4). t_{0.975, df} SE alone (the half-width) is the smallest *observed* difference that
  would be called a difference; a true difference of that size is found only half the time.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["betainc", "t_cdf", "t_quantile", "Interval", "mean_ci", "Difference", "welch",
           "verdict", "detectable_difference"]


def betainc(a: float, b: float, x: float) -> float:
    """Regularized incomplete beta function I_x(a, b), a, b > 0, 0 <= x <= 1."""
    if not (a > 0 and b > 0):
        raise ValueError(f"betainc: a = {a}, b = {b}: need a, b > 0")
    if not 0.0 <= x <= 1.0:
        raise ValueError(f"betainc: x = {x}: need 0 <= x <= 1")
    if x == 0.0 or x == 1.0:
        return x
    # the continued fraction converges fast for x < (a + 1) / (a + b + 2); else use symmetry
    if x > (a + 1.0) / (a + b + 2.0):
        return 1.0 - betainc(b, a, 1.0 - x)
    ln_front = (math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b)
                + a * math.log(x) + b * math.log1p(-x))
    tiny = 1e-300
    c, d = 1.0, 1.0 - (a + b) * x / (a + 1.0)
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 1000):
        for num in (m * (b - m) * x / ((a + 2 * m - 1) * (a + 2 * m)),
                    -(a + m) * (a + b + m) * x / ((a + 2 * m) * (a + 2 * m + 1))):
            d = 1.0 + num * d
            d = 1.0 / (d if abs(d) > tiny else tiny)
            c = 1.0 + num / c
            c = c if abs(c) > tiny else tiny
            h *= c * d
        if abs(c * d - 1.0) < 1e-15:
            break
    return math.exp(ln_front) * h / a


def t_cdf(t: float, df: float) -> float:
    """Distribution function of Student's t with ``df`` > 0 degrees of freedom (inf: normal)."""
    if math.isinf(df):
        return 0.5 * math.erfc(-t / math.sqrt(2.0))
    tail = 0.5 * betainc(df / 2.0, 0.5, df / (df + t * t))
    return 1.0 - tail if t >= 0 else tail


def t_quantile(p: float, df: float) -> float:
    """The t with ``t_cdf(t, df) = p``, 0 < p < 1 (bisection to a relative 1e-12)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"t_quantile: p = {p}: need 0 < p < 1")
    if not df > 0:
        raise ValueError(f"t_quantile: df = {df}: need df > 0")
    if p < 0.5:
        return -t_quantile(1.0 - p, df)
    lo, hi = 0.0, 1.0
    while t_cdf(hi, df) < p:
        lo, hi = hi, 2.0 * hi
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if t_cdf(mid, df) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * hi:
            break
    return 0.5 * (lo + hi)


@dataclass(frozen=True)
class Interval:
    """Mean of n values with its 95 % (``level``) Student-t confidence half-width."""
    n: int
    mean: float
    sd: float          # sample standard deviation (n - 1); NaN for n < 2
    se: float          # sd / sqrt(n)
    half: float        # t_{(1 + level)/2, n-1} * se; NaN for n < 2
    level: float = 0.95


def _finite(values) -> list:
    return [float(v) for v in values if v is not None and math.isfinite(float(v))]


def mean_ci(values, level: float = 0.95) -> Interval:
    """Mean and confidence half-width of the finite ``values`` (df = n - 1)."""
    xs = _finite(values)
    n = len(xs)
    if n == 0:
        return Interval(0, math.nan, math.nan, math.nan, math.nan, level)
    mean = math.fsum(xs) / n
    if n < 2:
        return Interval(1, mean, math.nan, math.nan, math.nan, level)
    sd = math.sqrt(math.fsum((x - mean) ** 2 for x in xs) / (n - 1))
    se = sd / math.sqrt(n)
    return Interval(n, mean, sd, se, t_quantile(0.5 + level / 2.0, n - 1) * se, level)


@dataclass(frozen=True)
class Difference:
    """``diff = mean(a) - mean(b)`` with Welch's SE, df and confidence half-width."""
    diff: float
    se: float
    df: float
    half: float
    level: float = 0.95


def welch(a, b, level: float = 0.95) -> Difference:
    """Welch's interval for the difference of the means of ``a`` and ``b`` (each n >= 2; else
    the half-width is NaN). Two ensembles without scatter give se = 0 and half = 0."""
    ia, ib = mean_ci(a, level), mean_ci(b, level)
    diff = ia.mean - ib.mean
    if ia.n < 2 or ib.n < 2:
        return Difference(diff, math.nan, math.nan, math.nan, level)
    va, vb = ia.se ** 2, ib.se ** 2
    se = math.sqrt(va + vb)
    if se == 0.0:
        return Difference(diff, 0.0, math.inf, 0.0, level)
    df = (va + vb) ** 2 / (va ** 2 / (ia.n - 1) + vb ** 2 / (ib.n - 1))
    return Difference(diff, se, df, t_quantile(0.5 + level / 2.0, df) * se, level)


def verdict(diff: float, half: float, unit: str = "deg", level: float = 0.95) -> str:
    """"indistinguishable at 95 %" when |diff| <= half, else "differs by X +- Y unit"; without
    a half-width (one seed on a side) no verdict, only the difference."""
    pct = f"{100 * level:g} %"
    if not math.isfinite(diff):
        return "not measured"
    if not math.isfinite(half):
        return (f"no verdict: {diff:+.2f} {unit} apart, scatter not measured "
                "(needs 2 seeds or more)")
    if abs(diff) <= half:
        return f"indistinguishable at {pct}"
    return f"differs by {diff:+.2f} +- {half:.2f} {unit}"


def detectable_difference(se: float, df: float, level: float = 0.95, power: float = 0.8) -> float:
    """(t_{(1 + level)/2, df} + t_{power, df}) * se: the smallest true difference a two-sided
    test at ``level`` detects with probability ``power``; NaN when se or df is not finite."""
    if not (math.isfinite(se) and df > 0):
        return math.nan
    return (t_quantile(0.5 + level / 2.0, df) + t_quantile(power, df)) * se
