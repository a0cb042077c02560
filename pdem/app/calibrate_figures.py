"""The pictures of ``pdem calibrate`` (:mod:`pdem.app.calibrate`):

* ``measures.png``: every target against every varied parameter: the seed mean of each
  evaluation with its standard error (the seeds' sd / sqrt(n)), the target value with its
  tolerance as a band and, with one parameter, the emulator's mean and 95 % band;
* ``convergence.png``: after each evaluation, the emulator's prediction (95 %) at the posterior
  mode for every target, against the target band, and the probability of being within it;
* ``posterior.png``: the marginal posterior density of each parameter and, with two or more,
  the joint posterior of the first two on the grid with the evaluated points.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["draw_all"]


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def measures(path, record, targets, params) -> None:
    plt = _pyplot()
    evals = record["evaluations"]
    fig, axes = plt.subplots(len(targets), len(params), squeeze=False,
                             figsize=(4.2 * len(params), 3.2 * len(targets)))
    for i, t in enumerate(targets):
        for j, p in enumerate(params):
            ax = axes[i][j]
            x = [e["parameters"][p.name] for e in evals]
            m = [e["measures"][t.name] for e in evals]
            y = [v["mean"] for v in m]
            se = [v["sd"] / math.sqrt(v["n"]) if v["n"] > 1 and math.isfinite(v["sd"]) else 0.0
                  for v in m]
            ax.axhspan(t.value - t.tolerance, t.value + t.tolerance, color="tab:green", alpha=0.2,
                       label=f"target {t.value:g} +- {t.tolerance:g}")
            if len(params) == 1 and record.get("gps"):
                grid = np.linspace(0.0, 1.0, 201)[:, None]
                mu, s = record["gps"][i].predict(grid)
                xs = p.lo + grid[:, 0] * (p.hi - p.lo)
                ax.plot(xs, mu, color="tab:blue", lw=1, label="emulator")
                ax.fill_between(xs, mu - 1.96 * s, mu + 1.96 * s, color="tab:blue", alpha=0.15)
            ax.errorbar(x, y, yerr=se, fmt="o", ms=4, color="k", capsize=2,
                        label="evaluations (mean +- SE)")
            ax.axvline(record["best"][p.name], color="tab:red", lw=1, ls="--", label="calibrated")
            ax.set_xlabel(p.name)
            ax.set_ylabel(t.name)
            if i == 0 and j == 0:
                ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def convergence(path, record, targets) -> None:
    plt = _pyplot()
    prog = record["progress"]
    n = np.arange(1, len(prog) + 1)
    fig, axes = plt.subplots(len(targets) + 1, 1, sharex=True, squeeze=False,
                             figsize=(6, 2.4 * (len(targets) + 1)))
    for i, t in enumerate(targets):
        ax = axes[i][0]
        mu = np.array([q["prediction"][t.name]["mean"] for q in prog])
        s = np.array([q["prediction"][t.name]["sd"] for q in prog])
        ax.axhspan(t.value - t.tolerance, t.value + t.tolerance, color="tab:green", alpha=0.2)
        ax.errorbar(n, mu, yerr=1.96 * s, fmt="o-", ms=3, capsize=2)
        ax.set_ylabel(f"{t.name}\nat the mode")
        axes[-1][0].plot(n, [q["prediction"][t.name]["hit_probability"] for q in prog], "o-",
                         ms=3, label=t.name)
    ax = axes[-1][0]
    ax.axhline(0.95, color="k", lw=0.8, ls=":")
    ax.set_ylim(0, 1.02)
    ax.set_ylabel("P(within\ntolerance)")
    ax.set_xlabel("evaluations")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def posterior(path, record, params) -> None:
    plt = _pyplot()
    post = record["posterior"]["parameters"]
    d = len(params)
    fig, axes = plt.subplots(1, d + (1 if d > 1 else 0), squeeze=False, figsize=(4 * (d + 1), 3.3))
    for j, p in enumerate(params):
        ax = axes[0][j]
        q = post[p.name]
        ax.plot(q["grid"], q["density"], color="tab:blue")
        ax.axvspan(q["lo95"], q["hi95"], color="tab:blue", alpha=0.1, label="95 % credible")
        ax.axvline(record["best"][p.name], color="tab:red", ls="--", lw=1, label="calibrated")
        ax.set_xlabel(p.name)
        ax.set_ylabel("posterior density")
        if j == 0:
            ax.legend(fontsize=7)
    if d > 1:
        ax = axes[0][d]
        full = record["posterior_full"]
        pts, w = full["points"], full["weights"]
        a, b = params[0], params[1]
        axis0, axis1 = np.unique(pts[:, 0]), np.unique(pts[:, 1])
        img = np.zeros((len(axis0), len(axis1)))
        i0 = np.searchsorted(axis0, pts[:, 0])
        i1 = np.searchsorted(axis1, pts[:, 1])
        np.add.at(img, (i0, i1), w)
        ax.imshow(img.T, origin="lower", aspect="auto", cmap="Blues",
                  extent=(a.lo, a.hi, b.lo, b.hi))
        ax.plot([e["parameters"][a.name] for e in record["evaluations"]],
                [e["parameters"][b.name] for e in record["evaluations"]], "k.", ms=4,
                label="evaluations")
        ax.plot([record["best"][a.name]], [record["best"][b.name]], "r*", ms=10,
                label="calibrated")
        ax.set_xlabel(a.name)
        ax.set_ylabel(b.name)
        ax.legend(fontsize=7)
        ax.set_title("joint posterior" + (" (summed over the others)" if d > 2 else ""),
                     fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def draw_all(out_dir, record, targets, params, notes) -> list:
    """Every picture that can be drawn; a failure is a note, not an error."""
    written = []
    for name, draw in (("measures.png", lambda p: measures(p, record, targets, params)),
                       ("convergence.png", lambda p: convergence(p, record, targets)),
                       ("posterior.png", lambda p: posterior(p, record, params))):
        try:
            draw(out_dir / name)
            written.append(name)
        except Exception as exc:  # noqa: BLE001 - the pictures are a convenience
            notes.append(f"{name} not written: {type(exc).__name__}: {exc}")
    return written
