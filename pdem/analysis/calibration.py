"""Bayesian calibration of scene parameters against measured targets, with seeds as noise.

Every evaluation is an ensemble: the scene at one parameter vector x, run with ``n`` seeds; per
measured quantity (a *target*: the angle of repose, the packing fraction ...) it gives the seed
mean and the seeds' sample variance. This module turns a list of such evaluations into

* one **Gaussian-process emulator** per target of the ensemble-mean response f_k(x) over the
  parameter box scaled to [0, 1]^d (Rasmussen & Williams 2006, *Gaussian Processes for Machine
  Learning*, MIT Press: Alg. 2.1 for the posterior, Eq. 4.17 for the Matern 5/2 kernel with one
  length scale per parameter, Eq. 5.8 for the log marginal likelihood whose maximum gives the
  hyperparameters, Sec. 2.7 for the constant mean estimated with the data, which adds
  ``(1 - 1' K^-1 k*)^2 / (1' K^-1 1)`` to the predictive variance). The noise of evaluation i is
  *known*, not fitted: the pooled seed variance s_p^2 = sum (n_i - 1) s_i^2 / sum (n_i - 1) over
  every evaluation (one scatter for the whole box: three seeds alone give a poor variance)
  divided by its n_i seeds. With one seed per evaluation (no pooled degrees of freedom) the
  noise variance is a hyperparameter fitted with the others.
* the **posterior** over x given targets y*_k +- tau_k (tau_k: the measured value's standard
  uncertainty): uniform prior on the box and the likelihood integrated over the emulator's
  uncertainty, ``E[L(x)] = prod_k N(y*_k; mu_k(x), s_k(x)^2 + tau_k^2)`` (Kennedy & O'Hagan
  2001, J. R. Stat. Soc. B 63:425-464, Sec. 4, without their discrepancy term), evaluated on a
  grid of the box; its mode (the calibrated parameters), mean, standard deviation, 95 %
  credible interval per parameter and the correlations between parameters (a strong
  correlation with a long credible interval is the trade-off of two parameters against one
  target: the data do not determine both).
* the **next evaluation**: the grid point where the likelihood is most uncertain,
  ``argmax Var[L(x)]`` (Kandasamy, Schneider & Poczos 2017, Artif. Intell. 243:45-56, "BAPE"),
  with, for a Gaussian likelihood and f_k ~ N(mu_k, s_k^2),
  ``E[L_k^2] = N(y*_k; mu_k, s_k^2 + tau_k^2 / 2) / (2 sqrt(pi) tau_k)`` and
  ``Var[L] = prod_k E[L_k^2] - prod_k E[L_k]^2``; every third evaluation after the initial
  design is the posterior mode instead (so that the calibrated point is itself evaluated). The
  initial design is the first ``2 d + 1`` points of the Halton sequence after its origin
  (Halton 1960, Numer. Math. 2:84-90; ``scipy.stats.qmc.Halton`` unscrambled). Every choice is
  a deterministic function of the evaluations so far, so a calibration resumed from its record
  proposes what the uninterrupted one would have.
* the **stopping rule** (:func:`reached`): the emulator gives at least 95 % probability that
  the ensemble mean at the calibrated parameters lies within +- tau_k of every target (the
  caller tries it once the initial design is complete).

Units are the targets' own (degrees for angles). Uses numpy and scipy (``scipy.optimize`` for
the hyperparameters, ``scipy.special`` for the normal distribution, ``scipy.stats.qmc``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Target", "GaussianProcess", "fit_gp", "pooled_variance", "initial_design",
           "grid", "posterior", "propose", "reached", "hit_probability"]

SQRT5 = math.sqrt(5.0)
EXPLOIT_EVERY = 3          # after the initial design, every third evaluation is the mode
GRID_POINTS = {1: 401, 2: 81, 3: 31}   # per axis: 401, 6561 and 29791 points in all


@dataclass(frozen=True)
class Target:
    """A measured value with its standard uncertainty (same units)."""
    name: str
    value: float
    tolerance: float


def _matern52(a: np.ndarray, b: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """Matern 5/2 correlation (R&W Eq. 4.17) of rows of ``a`` (n, d) and ``b`` (m, d)."""
    diff = (a[:, None, :] - b[None, :, :]) / scales
    r = np.sqrt(np.sum(diff * diff, axis=-1))
    return (1.0 + SQRT5 * r + 5.0 / 3.0 * r * r) * np.exp(-SQRT5 * r)


class GaussianProcess:
    """The fitted emulator of one target (see the module docstring); ``predict(u)`` gives the
    mean and standard deviation of the ensemble-mean response at scaled points ``u`` (m, d)."""

    def __init__(self, u, y, noise, signal, scales, fitted_noise=None):
        self.u = np.asarray(u, float)
        self.scale_y = float(np.std(y)) if len(y) > 1 and np.std(y) > 0 else 1.0
        self.shift_y = float(np.mean(y))
        self.y = (np.asarray(y, float) - self.shift_y) / self.scale_y
        self.noise = np.asarray(noise, float) / self.scale_y ** 2
        self.signal, self.scales = float(signal), np.asarray(scales, float)
        self.fitted_noise = fitted_noise
        k = self.signal ** 2 * _matern52(self.u, self.u, self.scales)
        k[np.diag_indices_from(k)] += self.noise + 1e-10
        self.chol = np.linalg.cholesky(k)
        ones = np.ones(len(self.y))
        self._kinv_one = self._solve(ones)
        self._denom = float(ones @ self._kinv_one)
        self.mean = float(self._kinv_one @ self.y) / self._denom
        self._alpha = self._solve(self.y - self.mean)

    def _solve(self, b):
        z = np.linalg.solve(self.chol, b)
        return np.linalg.solve(self.chol.T, z)

    def log_marginal_likelihood(self) -> float:
        """R&W Eq. 5.8 of the standardized data, with the estimated constant mean."""
        r = self.y - self.mean
        return float(-0.5 * r @ self._alpha - np.sum(np.log(np.diag(self.chol)))
                     - 0.5 * len(r) * math.log(2.0 * math.pi))

    def predict(self, u) -> tuple:
        u = np.atleast_2d(np.asarray(u, float))
        ks = self.signal ** 2 * _matern52(u, self.u, self.scales)          # (m, n)
        mu = self.mean + ks @ self._alpha
        v = np.linalg.solve(self.chol, ks.T)                                  # (n, m)
        var = self.signal ** 2 - np.sum(v * v, axis=0)
        extra = 1.0 - ks @ self._kinv_one
        var = np.maximum(var + extra * extra / self._denom, 1e-12)
        return self.shift_y + self.scale_y * mu, self.scale_y * np.sqrt(var)


def pooled_variance(variances, counts) -> tuple:
    """``(s_p^2, degrees of freedom)`` of the per-evaluation seed variances (NaN for n < 2)."""
    num, dof = 0.0, 0
    for s2, n in zip(variances, counts):
        if n >= 2 and s2 is not None and math.isfinite(s2):
            num += (n - 1) * s2
            dof += n - 1
    return (num / dof if dof else math.nan), dof


def fit_gp(u, y, counts, pooled: float) -> GaussianProcess:
    """The emulator of one target from scaled points ``u`` (n, d), seed means ``y`` (n,) and
    seed counts: hyperparameters (signal sd, length scales, and the noise when ``pooled`` is
    NaN) maximizing the log marginal likelihood (L-BFGS-B from three deterministic starts)."""
    from scipy.optimize import minimize

    u = np.atleast_2d(np.asarray(u, float))
    y = np.asarray(y, float)
    counts = np.asarray(counts, float)
    d = u.shape[1]
    sy = float(np.std(y)) if len(y) > 1 and np.std(y) > 0 else 1.0
    learn_noise = not math.isfinite(pooled)
    known = None if learn_noise else pooled / counts

    def build(theta):
        signal = math.exp(theta[0])
        scales = np.exp(theta[1:1 + d])
        noise = (math.exp(2 * theta[-1]) * sy ** 2 / counts) if learn_noise else known
        return GaussianProcess(u, y, noise, signal, scales,
                               math.exp(2 * theta[-1]) * sy ** 2 if learn_noise else None)

    if len(y) < 3:          # too few points to fit: a smooth prior of the data's own spread
        theta = [0.0] + [math.log(0.5)] * d + ([math.log(0.3)] if learn_noise else [])
        return build(np.array(theta))

    def nll(theta):
        try:
            return -build(theta).log_marginal_likelihood()
        except np.linalg.LinAlgError:
            return 1e10

    bounds = [(math.log(0.05), math.log(20.0))] + [(math.log(0.05), math.log(10.0))] * d
    if learn_noise:
        bounds.append((math.log(1e-3), math.log(2.0)))
    best = None
    for start in (0.2, 0.5, 1.5):
        theta0 = [0.0] + [math.log(start)] * d + ([math.log(0.3)] if learn_noise else [])
        res = minimize(nll, np.array(theta0), method="L-BFGS-B", bounds=bounds)
        if best is None or res.fun < best.fun:
            best = res
    return build(best.x)


def initial_design(d: int) -> np.ndarray:
    """The first ``2 d + 1`` points of the unscrambled Halton sequence after its origin."""
    from scipy.stats import qmc
    return qmc.Halton(d, scramble=False).random(2 * d + 2)[1:]


def grid(d: int) -> np.ndarray:
    """The evaluation grid of the posterior and the acquisition on [0, 1]^d."""
    axis = np.linspace(0.0, 1.0, GRID_POINTS.get(d, 11))
    mesh = np.meshgrid(*([axis] * d), indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=1)


def _log_normal(x, mu, var):
    return -0.5 * (x - mu) ** 2 / var - 0.5 * np.log(2.0 * math.pi * var)


def _likelihood_terms(gps, targets, points) -> tuple:
    """``(log E[L], log E[L^2])`` at ``points`` (module docstring)."""
    log_e = np.zeros(len(points))
    log_e2 = np.zeros(len(points))
    for gp, t in zip(gps, targets):
        mu, s = gp.predict(points)
        tau2 = t.tolerance ** 2
        log_e += _log_normal(t.value, mu, s * s + tau2)
        log_e2 += _log_normal(t.value, mu, s * s + tau2 / 2.0) - math.log(2.0 * math.sqrt(math.pi)
                                                                         * t.tolerance)
    return log_e, log_e2


def posterior(gps, targets, d: int) -> dict:
    """The posterior over the scaled box (module docstring): ``mode`` (d,), ``mean``, ``sd``,
    ``lo95``, ``hi95`` (per parameter, scaled), ``correlation`` (d, d), the grid ``points`` and
    their normalized ``weights``."""
    pts = grid(d)
    log_e, _ = _likelihood_terms(gps, targets, pts)
    w = np.exp(log_e - np.max(log_e))
    w /= w.sum()
    mean = w @ pts
    cov = (pts - mean).T @ ((pts - mean) * w[:, None])
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    corr = cov / np.outer(np.maximum(sd, 1e-300), np.maximum(sd, 1e-300))
    lo, hi = [], []
    for j in range(d):
        order = np.argsort(pts[:, j], kind="stable")
        cdf = np.cumsum(w[order])
        lo.append(float(pts[order[np.searchsorted(cdf, 0.025)], j]))
        hi.append(float(pts[order[min(np.searchsorted(cdf, 0.975), len(cdf) - 1)], j]))
    return {"mode": pts[int(np.argmax(w))], "mean": mean, "sd": sd, "lo95": np.array(lo),
            "hi95": np.array(hi), "correlation": corr, "points": pts, "weights": w}


def propose(u_done, gps, targets, d: int) -> tuple:
    """``(u_next (d,), why)``: the next scaled point after the evaluations at ``u_done``
    (module docstring); ``why`` is "initial design", "posterior mode" or "most uncertain
    likelihood"."""
    n = len(u_done)
    design = initial_design(d)
    if n < len(design):
        return design[n], "initial design"
    if (n - len(design)) % EXPLOIT_EVERY == EXPLOIT_EVERY - 1:
        return posterior(gps, targets, d)["mode"], "posterior mode"
    pts = grid(d)
    log_e, log_e2 = _likelihood_terms(gps, targets, pts)
    # log Var[L] = log E[L^2] + log(1 - E[L]^2 / E[L^2]); the ratio is <= 1 by Jensen
    ratio = np.minimum(2.0 * log_e - log_e2, -1e-12)
    log_var = log_e2 + np.log(-np.expm1(ratio))
    return pts[int(np.argmax(log_var))], "most uncertain likelihood"


def hit_probability(gp, target: Target, u) -> float:
    """P(|f(u) - y*| <= tau) under the emulator's predictive distribution at scaled ``u``."""
    from scipy.special import ndtr
    mu, s = gp.predict(np.atleast_2d(u))
    hi = (target.value + target.tolerance - mu[0]) / s[0]
    lo = (target.value - target.tolerance - mu[0]) / s[0]
    return float(ndtr(hi) - ndtr(lo))


def reached(gps, targets, u, level: float = 0.95) -> bool:
    """Whether every target's hit probability at ``u`` is at least ``level``."""
    return all(hit_probability(gp, t, u) >= level for gp, t in zip(gps, targets))
