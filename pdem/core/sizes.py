"""Radius distributions of particle blocks and inlets: seeded sampling, and the statistics of a
requested distribution (closed forms) and of sampled radii.

A distribution is an object with the fields of :class:`pdem.scene.RadiusDistribution`:
``distribution`` (``"lognormal"`` | ``"normal"`` | ``"uniform"`` | ``"discrete"``), ``min`` and
``max`` (the support [m]; discrete: the smallest and largest of ``radii``), ``median`` and
``sigma`` (lognormal: ln r ~ N(ln median, sigma^2) before truncation), ``mean`` and ``std``
(normal: r ~ N(mean, std^2) before truncation), ``radii`` [m] and ``number_fractions``
(discrete, normalised to sum 1).

Sampling (:func:`sample_radii`)
-------------------------------
The radius of particle k (0-based, in the order the block or inlet creates its particles) is
element ``k % CHUNK`` of chunk ``k // CHUNK``, and chunk c is drawn from its own generator
``numpy.random.default_rng([seed, RADIUS_STREAM, c])``: a stream separate from the positions'
``default_rng(seed)`` (which stays exactly what it is for a single radius), fixed by the seed
and k alone. Every rank computes the same radii whatever the rank count, and a restart needs no
generator state (the inserted count is enough).

* uniform: r = min + u (max - min), u = ``rng.random()`` (uniform in radius, not in volume);
* discrete: the radius of index i is picked when C_(i-1) <= u < C_i, C the cumulative number
  fractions (the last set to exactly 1), u = ``rng.random()``;
* normal: r = mean + std z, lognormal: r = exp(ln median + sigma z), z =
  ``rng.standard_normal()``, truncated to [min, max] by rejection: draws outside are dropped and
  drawing goes on in blocks of CHUNK until the chunk is full. Rejection gives exact samples of
  the truncated law with numpy alone (an inverse normal CDF would need scipy, which pdem does
  not depend on); it costs 1 / P draws per radius, P = Phi(beta) - Phi(alpha) the truncation's
  :func:`acceptance`, which the scene reader requires to be >= MIN_ACCEPTANCE.

Statistics (:func:`requested_stats`, :func:`sample_stats`)
----------------------------------------------------------
``mean`` and ``std`` of the radius (by number) [m] and ``d10``, ``d50``, ``d90``: the diameters
[m] below which 10, 50 and 90 % of the mass lies (mass of a sphere ~ r^3, one material per block
or inlet). For the requested distribution they are closed forms of the truncated laws (Johnson,
Kotz & Balakrishnan 1994, Continuous Univariate Distributions vol. 1, 2nd ed.: ch. 13 for the
truncated normal, ch. 14 for the lognormal's moments), the mass quantiles by bisection of the
closed-form mass CDF. For a discrete distribution (and for a sample) d_q is twice the smallest
radius at which the cumulative mass fraction reaches q.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

CHUNK = 4096                 # radii per generator (chunk) of a block's or an inlet's stream
RADIUS_STREAM = 0x72616469   # the radii's stream tag in the SeedSequence entropy ("radi")
MIN_ACCEPTANCE = 1e-3        # smallest fraction of a normal / lognormal that [min, max] may keep
QUANTILES = (("d10", 0.1), ("d50", 0.5), ("d90", 0.9))
_STEP_TOL = 1e-12            # cumulative mass fractions reaching q to rounding count as reached


def _phi(z: float) -> float:
    """Standard normal density."""
    return math.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi) if math.isfinite(z) else 0.0


def _Phi(z: float) -> float:
    """Standard normal CDF, 0.5 (1 + erf(z / sqrt 2))."""
    return 0.5 * (1.0 + math.erf(z / math.sqrt(2.0)))


def _bounds(dist) -> tuple[float, float, float, float]:
    """(centre, scale, alpha, beta): the underlying normal of a normal / lognormal law and its
    standardised truncation points."""
    if dist.distribution == "normal":
        mu, s, a, b = dist.mean, dist.std, dist.min, dist.max
    else:
        mu, s, a, b = math.log(dist.median), dist.sigma, math.log(dist.min), math.log(dist.max)
    return mu, s, (a - mu) / s, (b - mu) / s


def acceptance(dist) -> float:
    """P = Phi(beta) - Phi(alpha): the fraction of the untruncated normal / lognormal law inside
    [min, max] (1 for uniform and discrete)."""
    if dist.distribution not in ("normal", "lognormal"):
        return 1.0
    _, _, alpha, beta = _bounds(dist)
    return _Phi(beta) - _Phi(alpha)


# ------------------------------------------------------------------------------------ sampling

@lru_cache(maxsize=64)
def _chunk(dist, seed: int, c: int) -> np.ndarray:
    """The CHUNK radii of chunk ``c`` of the stream of ``seed`` (module docstring)."""
    rng = np.random.default_rng([int(seed), RADIUS_STREAM, int(c)])
    kind = dist.distribution
    if kind == "uniform":
        out = dist.min + rng.random(CHUNK) * (dist.max - dist.min)
    elif kind == "discrete":
        cum = np.cumsum(np.asarray(dist.number_fractions, float))
        cum[-1] = 1.0
        idx = np.searchsorted(cum, rng.random(CHUNK), side="right")
        out = np.asarray(dist.radii, float)[np.minimum(idx, len(cum) - 1)]
    else:
        parts, have = [], 0
        while have < CHUNK:
            z = rng.standard_normal(CHUNK)
            r = (dist.mean + dist.std * z if kind == "normal"
                 else np.exp(math.log(dist.median) + dist.sigma * z))
            r = r[(r >= dist.min) & (r <= dist.max)]
            parts.append(r)
            have += len(r)
        out = np.concatenate(parts)[:CHUNK]
    out.setflags(write=False)
    return out


def sample_radii(dist, seed: int, start: int, n: int) -> np.ndarray:
    """Radii [m] of particles ``start`` .. ``start + n - 1`` of the stream of ``seed`` (module
    docstring), shape (n,)."""
    if n <= 0:
        return np.zeros(0)
    first, last = start // CHUNK, (start + n - 1) // CHUNK
    parts = np.concatenate([_chunk(dist, int(seed), c) for c in range(first, last + 1)])
    off = start - first * CHUNK
    return parts[off:off + n].copy()


# ------------------------------------------------------------------------------ closed forms

def _partial_moments(alpha: float, beta: float, kmax: int) -> list[float]:
    """I_k = integral over [alpha, beta] of z^k phi(z) dz, k = 0..kmax (recursion
    I_k = (k - 1) I_(k-2) + alpha^(k-1) phi(alpha) - beta^(k-1) phi(beta), by parts)."""
    pa, pb = _phi(alpha), _phi(beta)
    moments = [_Phi(beta) - _Phi(alpha), pa - pb]
    for k in range(2, kmax + 1):
        ta = alpha ** (k - 1) * pa if pa else 0.0
        tb = beta ** (k - 1) * pb if pb else 0.0
        moments.append((k - 1) * moments[k - 2] + ta - tb)
    return moments


def _normal_partial(mu: float, s: float, alpha: float, zeta: float, k: int) -> float:
    """integral over [alpha, zeta] of (mu + s z)^k phi(z) dz (binomial expansion)."""
    m = _partial_moments(alpha, zeta, k)
    return sum(math.comb(k, j) * mu ** (k - j) * s ** j * m[j] for j in range(k + 1))


def _lognormal_partial(mu: float, s: float, alpha: float, zeta: float, k: int) -> float:
    """integral over ln r in [mu + s alpha, mu + s zeta] of r^k dP for ln r ~ N(mu, s^2):
    exp(k mu + k^2 s^2 / 2) (Phi(zeta - k s) - Phi(alpha - k s)) (completing the square in the
    normal integral; JKB 1994 ch. 14)."""
    return math.exp(k * mu + 0.5 * (k * s) ** 2) * (_Phi(zeta - k * s) - _Phi(alpha - k * s))


def _partial(dist, x: float, k: int) -> float:
    """Unnormalised integral of r^k over the law's support below x [m]."""
    kind = dist.distribution
    if kind == "uniform":
        return (x ** (k + 1) - dist.min ** (k + 1)) / (k + 1)
    mu, s, alpha, _ = _bounds(dist)
    if kind == "normal":
        return _normal_partial(mu, s, alpha, (x - mu) / s, k)
    return _lognormal_partial(mu, s, alpha, (math.log(x) - mu) / s, k)


def raw_moment(dist, k: int) -> float:
    """E[r^k] [m^k] of the (truncated) distribution."""
    if dist.distribution == "discrete":
        return float(sum(f * r ** k for r, f in zip(dist.radii, dist.number_fractions)))
    return _partial(dist, dist.max, k) / _partial(dist, dist.max, 0)


def _mass_quantile(dist, q: float) -> float:
    """Radius [m] below which the fraction q of the mass lies."""
    if dist.distribution == "discrete":
        order = np.argsort(dist.radii)
        r = np.asarray(dist.radii, float)[order]
        w = (np.asarray(dist.number_fractions, float) * r ** 3)[order]
        return float(r[_first_reaching(np.cumsum(w) / w.sum(), q)])
    total = _partial(dist, dist.max, 3)
    lo, hi = dist.min, dist.max
    for _ in range(200):           # bisection to the last bit of [min, max]
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        if _partial(dist, mid, 3) / total < q:
            lo = mid
        else:
            hi = mid
    return hi


def _first_reaching(cum: np.ndarray, q: float) -> int:
    return int(min(np.searchsorted(cum, q - _STEP_TOL, side="left"), len(cum) - 1))


def requested_stats(dist) -> dict:
    """``mean``, ``std`` [m] of the radius and ``d10``, ``d50``, ``d90`` [m] (diameters by mass)
    of the requested distribution (closed forms: module docstring)."""
    mean = raw_moment(dist, 1)
    var = max(raw_moment(dist, 2) - mean * mean, 0.0)
    out = {"mean": mean, "std": math.sqrt(var)}
    for name, q in QUANTILES:
        out[name] = 2.0 * _mass_quantile(dist, q)
    return out


def sample_stats(radii: np.ndarray) -> dict:
    """``count``, ``mean``, ``std`` (population, ddof 0) [m] of the radii and ``d10``, ``d50``,
    ``d90`` [m]: twice the smallest radius at which the cumulative mass fraction (mass ~ r^3)
    reaches 10, 50, 90 %."""
    r = np.sort(np.asarray(radii, float))
    out = {"count": int(len(r))}
    if len(r) == 0:
        return out
    out["mean"] = float(r.mean())
    out["std"] = float(r.std())
    cum = np.cumsum(r ** 3)
    cum /= cum[-1]
    for name, q in QUANTILES:
        out[name] = 2.0 * float(r[_first_reaching(cum, q)])
    return out


def number_fractions_from_mass(radii, mass_fractions) -> tuple[float, ...]:
    """Number fractions n_i = (w_i / r_i^3) / sum_j (w_j / r_j^3) of mass fractions w_i of
    spheres of one density (mass ~ r^3: the number / volume conversion q_3 ~ x^3 q_0 of ISO
    9276-1:1998, Representation of results of particle size analysis, sec. 5)."""
    raw = [w / r ** 3 for r, w in zip(radii, mass_fractions)]
    total = sum(raw)
    return tuple(x / total for x in raw)


def describe(dist) -> str:
    """One-line description of a distribution, as a scene writes it."""
    kind = dist.distribution
    if kind == "discrete":
        radii = ", ".join(f"{r:g}" for r in dist.radii)
        fractions = ", ".join(f"{f:.4g}" for f in dist.number_fractions)
        return f"discrete: radii [{radii}] m, number fractions [{fractions}]"
    if kind == "uniform":
        return f"uniform in [{dist.min:g}, {dist.max:g}] m"
    if kind == "normal":
        head = f"normal mean {dist.mean:g} m, std {dist.std:g} m"
    else:
        head = f"lognormal median {dist.median:g} m, sigma {dist.sigma:g}"
    return f"{head}, truncated to [{dist.min:g}, {dist.max:g}] m"
