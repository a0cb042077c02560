#!/usr/bin/env python3
"""Which calibration method reaches a target in the fewest evaluations? A comparison on the
measured response of the embedded ``column-collapse`` scene.

The response (the angle of repose against rolling friction, and against sliding friction) is
read from ``docs/calibration/column-collapse-response.json`` (every member of the scan behind
it, seed by seed: ``scripts/calibration_methods.py --scan`` writes it from run folders). An
emulator of it stands in for the scene so that every method can be tried on many targets and
noise draws: its mean is a least-squares fit ``a + b (1 - exp(-r / c))`` to the seed means at
each sliding friction (linear in friction between the scanned values), its noise a normal draw
with the pooled seed standard deviation per seed, averaged over ``--seeds`` seeds, exactly the
ensemble an evaluation of ``pdem calibrate`` is.

Methods (each gets the same budget and the same noisy evaluations; its *recommendation* after
each evaluation is what it would hand back if stopped there):

* ``pdem``: :mod:`pdem.analysis.calibration` (Gaussian-process emulator with the pooled seed
  scatter as known noise, BAPE acquisition, posterior mode as the recommendation).
* ``grainlearning``: GrainLearning's iterative Bayesian filter (``BayesianCalibration`` with a
  ``DynamicSystem``, SMC with ``ess_target`` 0.3, a Gaussian mixture proposal), batches of
  ``--gl-samples`` evaluations; the recommendation is its most probable sample. The target is
  passed as the second of two observation steps whose first (1) every sample matches: with a
  single scalar observation GrainLearning 2.0.5 divides by the observations' range (zero) in
  its error measure and stops with a ValueError. Needs the package (numpy < 2): run this
  script with a venv that has it.
* ``skopt``: scikit-optimize's ``gp_minimize`` on the squared standardized misfit
  ((y - y*) / tau)^2 with noise "gaussian"; recommendation: the best observed point.
* ``scipy``: ``scipy.optimize.minimize_scalar(method="bounded")`` (1 parameter) or
  Nelder-Mead from the centre of the box (2 parameters) on the same misfit; recommendation: the
  best observed point.

Metric: the number of evaluations after which the recommendation's *true* mean response is
within the tolerance of the target and stays there to the end of the budget (and the share of
trials whose recommendation is within it at the end).

    python scripts/calibration_methods.py --methods pdem,scipy [--params 1|2] [--trials 20]
    .venv-gl/bin/python scripts/calibration_methods.py --methods grainlearning
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
RESPONSE = ROOT / "docs" / "calibration" / "column-collapse-response.json"


# ------------------------------------------------------------------------------------------
# the emulator of the measured response
# ------------------------------------------------------------------------------------------

class Response:
    """Mean angle(friction, rolling) from the scan, and its seed scatter."""

    def __init__(self, path: Path):
        from scipy.optimize import curve_fit
        rows = json.loads(path.read_text())["members"]
        self.frictions = sorted({r["friction"] for r in rows})
        groups = {}
        for r in rows:
            if r["angle"] is not None:
                groups.setdefault((r["friction"], r["rolling_friction"]), []).append(r["angle"])
        dev = [a - np.mean(v) for v in groups.values() if len(v) > 1 for a in v]
        dof = sum(len(v) - 1 for v in groups.values() if len(v) > 1)
        self.sd = math.sqrt(sum(x * x for x in dev) / dof)
        self.fits = {}
        for f in self.frictions:
            rs = sorted(r for (ff, r) in groups if ff == f)
            ys = [np.mean(groups[(f, r)]) for r in rs]
            p, _ = curve_fit(lambda r, a, b, c: a + b * (1 - np.exp(-r / c)), rs, ys,
                             p0=[ys[0], ys[-1] - ys[0], 0.1],
                             bounds=([-10, -10, 0.005], [90, 90, 5]))
            self.fits[f] = p

    def _at(self, f, r):
        a, b, c = self.fits[f]
        return a + b * (1 - math.exp(-r / c))

    def mean(self, friction, rolling):
        fs = self.frictions
        friction = min(max(friction, fs[0]), fs[-1])
        for f0, f1 in zip(fs[:-1], fs[1:]):
            if f0 <= friction <= f1:
                w = (friction - f0) / (f1 - f0)
                return (1 - w) * self._at(f0, rolling) + w * self._at(f1, rolling)
        return self._at(fs[0], rolling)


# ------------------------------------------------------------------------------------------
# the methods: each returns the list of recommendations, one after every evaluation
# ------------------------------------------------------------------------------------------

def run_pdem(evaluate, lo, hi, target, tol, budget, seeds, stop=False):
    sys.path.insert(0, str(ROOT))
    from pdem.analysis import calibration as cal
    d = len(lo)
    t = [cal.Target("angle", target, tol)]
    us, ys, vs, recs = [], [], [], []
    gps = None
    for _ in range(budget):
        u, _why = cal.propose(np.array(us).reshape(-1, d), gps, t, d)
        x = lo + u * (hi - lo)
        m, v = evaluate(x)
        us.append(u)
        ys.append(m)
        vs.append(v)
        pooled, _ = cal.pooled_variance(vs, [seeds] * len(vs))
        gps = [cal.fit_gp(np.array(us), np.array(ys), [seeds] * len(ys), pooled)]
        mode = cal.posterior(gps, t, d)["mode"]
        recs.append(lo + mode * (hi - lo))
        if stop and cal.reached(gps, t, mode):
            break
    return recs


def run_grainlearning(evaluate, lo, hi, target, tol, budget, seeds, samples=5):
    from grainlearning import BayesianCalibration
    from grainlearning.dynamic_systems import DynamicSystem
    recs = []

    def callback(calib):
        out = []
        for x in calib.system.param_data:
            out.append(evaluate(np.asarray(x))[0])
        # two "steps": a first one that every sample matches (1) and the target; with one
        # scalar observation GrainLearning's error measure divides by its range, zero
        calib.system.set_sim_data(np.stack([np.ones(len(out)), out], axis=1)[:, None, :])

    calib = BayesianCalibration.from_dict({
        "num_iter": max(1, budget // samples), "callback": callback,
        "system": {"system_type": DynamicSystem, "param_names": [f"p{i}" for i in range(len(lo))],
                   "param_min": list(lo), "param_max": list(hi), "num_samples": samples,
                   "obs_data": [[1.0, target]], "ctrl_data": [0.0, 1.0], "sim_name": "cmp"},
        "inference": {"Bayes_filter": {"ess_target": 0.3},
                      "sampling": {"max_num_components": 1, "random_state": 0}},
        "save_fig": -1})
    import contextlib, io
    with contextlib.redirect_stdout(io.StringIO()):
        for _ in range(max(1, budget // samples)):
            calib.run_one_iteration()
            best = calib.get_most_prob_params()
            recs += [np.asarray(best)] * calib.system.num_samples
            if len(recs) >= budget:
                break
    return recs[:budget]


def run_skopt(evaluate, lo, hi, target, tol, budget, seeds):
    from skopt import gp_minimize
    recs, best = [], [math.inf, None]

    def f(x):
        m, _ = evaluate(np.asarray(x))
        mis = ((m - target) / tol) ** 2
        if mis < best[0]:
            best[:] = [mis, np.asarray(x)]
        recs.append(best[1])
        return mis

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gp_minimize(f, list(zip(lo, hi)), n_calls=max(budget, 3), n_initial_points=min(3, budget),
                    noise="gaussian", random_state=0)
    return recs[:budget]


def run_scipy(evaluate, lo, hi, target, tol, budget, seeds):
    from scipy.optimize import minimize, minimize_scalar
    recs, best = [], [math.inf, None]

    def f(x):
        x = np.clip(np.atleast_1d(np.asarray(x, float)), lo, hi)
        if len(recs) >= budget:
            return best[0]
        m, _ = evaluate(x)
        mis = ((m - target) / tol) ** 2
        if mis < best[0]:
            best[:] = [mis, x]
        recs.append(best[1])
        return mis

    if len(lo) == 1:
        minimize_scalar(lambda x: f([x]), bounds=(lo[0], hi[0]), method="bounded",
                        options={"maxiter": budget, "xatol": 1e-3})
    else:
        minimize(f, (lo + hi) / 2, method="Nelder-Mead",
                 options={"maxfev": budget, "initial_simplex": None})
    while len(recs) < budget:
        recs.append(best[1])
    return recs


METHODS = {"pdem": run_pdem, "grainlearning": run_grainlearning, "skopt": run_skopt,
           "scipy": run_scipy}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--methods", default="pdem,scipy")
    p.add_argument("--params", type=int, default=1, choices=[1, 2],
                   help="1: rolling friction 0-0.3 at friction 0.5; 2: friction 0.3-0.9 too")
    p.add_argument("--targets", default="14,18,22,26", help="angles [deg] (unseen by the methods)")
    p.add_argument("--tolerance", type=float, default=1.5)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--budget", type=int, default=30)
    p.add_argument("--trials", type=int, default=10)
    p.add_argument("--gl-samples", type=int, default=5)
    p.add_argument("--response", type=Path, default=RESPONSE)
    p.add_argument("--json", type=Path, default=None, help="append the results to this file")
    args = p.parse_args(argv)
    resp = Response(args.response)
    if args.params == 1:
        lo, hi = np.array([0.0]), np.array([0.3])
        truth = lambda x: resp.mean(0.5, float(x[0]))          # noqa: E731
    else:
        lo, hi = np.array([0.3, 0.0]), np.array([0.9, 0.3])
        truth = lambda x: resp.mean(float(x[0]), float(x[1]))  # noqa: E731
    targets = [float(t) for t in args.targets.split(",")]
    print(f"response: seed sd {resp.sd:.2f} deg; {args.seeds} seeds per evaluation (SE "
          f"{resp.sd / math.sqrt(args.seeds):.2f}); tolerance +-{args.tolerance} deg; budget "
          f"{args.budget}; {args.trials} trials x targets {targets}")
    results = {}
    for name in args.methods.split(","):
        reach = []
        for target in targets:
            for trial in range(args.trials):
                rng = np.random.default_rng(1000 * trial + int(10 * target))

                def evaluate(x):
                    draws = truth(x) + resp.sd * rng.standard_normal(args.seeds)
                    return float(np.mean(draws)), float(np.var(draws, ddof=1)) \
                        if args.seeds > 1 else math.nan

                kw = {"samples": args.gl_samples} if name == "grainlearning" else {}
                recs = METHODS[name](evaluate, lo, hi, target, args.tolerance, args.budget,
                                     args.seeds, **kw)
                ok = [x is not None and abs(truth(x) - target) <= args.tolerance for x in recs]
                # the evaluations after which the recommendation stays within the tolerance
                hit = next((i + 1 for i in range(len(ok)) if all(ok[i:])), None) \
                    if ok and ok[-1] else None
                reach.append(hit)
        got = [h for h in reach if h is not None]
        results[name] = {"reached": len(got), "trials": len(reach),
                         "median": float(np.median(got)) if got else None,
                         "p90": float(np.percentile(got, 90)) if got else None}
        r = results[name]
        print(f"{name:14s} reached {r['reached']}/{r['trials']} within {args.budget}; "
              f"evaluations to reach: median {r['median']}, 90th percentile {r['p90']}")
    if args.json:
        old = json.loads(args.json.read_text()) if args.json.is_file() else []
        old.append({"params": args.params, "targets": targets, "tolerance": args.tolerance,
                    "seeds": args.seeds, "budget": args.budget, "trials": args.trials,
                    "seed_sd": resp.sd, "results": results})
        args.json.write_text(json.dumps(old, indent=1))


if __name__ == "__main__":
    main()
