"""The survival panel: the Kaplan-Meier CDF of first passage times with its 95% band, both
Weibull fits and the trial length, as `evaluate --plot` and the study report draw it."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from kilobot_sim.survival import FirstPassageFit, weibull_cdf


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def draw_panel(ax, fit: FirstPassageFit, title: str, paper_t_f: float | None = None,
               unit: str = "s", fontsize: float = 7) -> None:
    """One panel on a matplotlib axis: fit's Kaplan-Meier CDF and band, ours (solid) and the
    authors' capped fit (dashed), the horizon, and the paper's t_f where given."""
    cd = fit.km_.cumulative_density_
    ci = fit.km_.confidence_interval_cumulative_density_
    t = cd.index.to_numpy(float)
    ax.step(t, cd.iloc[:, 0], where="post", color="k", lw=1, label="Kaplan–Meier")
    ax.fill_between(t, ci.iloc[:, 0], ci.iloc[:, 1], step="post", color="0.8",
                    label="95% band")
    ts = np.linspace(0, fit.horizon_ * 1.5, 200)
    if math.isfinite(fit.lambda_):
        ax.plot(ts, weibull_cdf(ts, fit.lambda_, fit.k_), "C0", label=f"ours t_f={fit.t_f_:.0f} {unit}")
    if math.isfinite(fit.capped_lambda_):
        ax.plot(ts, weibull_cdf(ts, fit.capped_lambda_, fit.capped_k_), "C1--",
                label=f"capped t_f={fit.capped_t_f_:.0f} {unit}")
    ax.axvline(fit.horizon_, color="r", lw=0.8, ls=":", label="horizon T")
    if paper_t_f:
        ax.axvline(paper_t_f, color="g", lw=0.8, label=f"paper's t_f {paper_t_f:.0f} s")
    ax.set_ylim(0, 1)
    ax.set_title(title + f"\nfound {100 * fit.fraction_found_:.0f}%"
                 + (", extrapolated" if fit.extrapolated_ else ""), fontsize=fontsize)
    ax.set_xlabel(f"t ({unit})", fontsize=fontsize)
    ax.set_ylabel("fraction found", fontsize=fontsize)
    ax.tick_params(labelsize=fontsize - 1)
    ax.legend(fontsize=fontsize - 2, loc="lower right")


def plot_fit(fit: FirstPassageFit, title: str, path: Path, paper_t_f: float | None = None,
             unit: str = "s") -> Path:
    """One panel written to path (its suffix picks the format: .png, .svg, .pdf), whole or not
    at all: drawn into a temporary file beside it, then renamed."""
    import os

    plt = _plt()
    path = Path(path)
    fig, ax = plt.subplots(figsize=(5.2, 4))
    draw_panel(ax, fit, title, paper_t_f, unit, fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    try:
        fig.savefig(tmp, dpi=120)
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)
    return path
