"""The report: every figure and table of what has been run, beside the paper's published values.

Writes report.md and a self-contained report.html (figures embedded; Markdown rendered by
markdown-it-py) into the results folder's report/ directory, with every figure as PNG and SVG.

How the numbers are made (the report says it again where they appear):
- Times are in the paper's unit, "s" = Kilobot ticks / 32; straight durations (D-bar) in Kilobot
  ticks (32 per s). The report's header says so once.
- Three fits per unit: ours (least squares on the Kaplan-Meier CDF, unbounded), the censored MLE,
  and the authors' capped fit (lambda <= 75 000 Kilobot ticks). Comparisons with the paper's numbers
  use the capped fit, as the paper's were made with it; our own conclusions use ours.
- Tables I and II: Bonferroni within one network size, every strategy counted (a failed fit or no
  finds is "worse" and flagged).
- Intervals: bootstrap 95% (BCa) over evaluations (baseline, EBNs) or over networks (per-N means).
"""
from __future__ import annotations

import base64
import math
from pathlib import Path

import numpy as np

from kilobot_sim.studies import stats as S
from kilobot_sim.studies.export import frame
from kilobot_sim.studies.runner import PAPER, SCALES
from kilobot_sim.studies.strategy import Strategy

FITS = {"ours": "t_f_paper_s", "capped": "capped_t_f_paper_s", "mle": "mle_t_f_paper_s"}
FIT_LABEL = {"ours": "ours (least squares on the KM CDF, unbounded)",
             "capped": "the authors' capped fit (λ ≤ 75 000 Kilobot ticks)",
             "mle": "censored MLE"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _pct(d: dict) -> str:
    return " / ".join(f"{d[k]:.0f}" for k in ("worse", "similar", "better"))


def _paper_pct(t) -> str:
    return " / ".join(f"{v:g}" for v in t) if t else "–"


def _log_y(ax, values) -> None:
    """A log y axis where there is something positive and finite to draw; otherwise a linear
    axis that says so (matplotlib cannot log-scale an axis without positive data)."""
    v = np.asarray([x for x in np.ravel(np.asarray(values, dtype=object))
                    if isinstance(x, (int, float, np.number))], float)
    if (np.isfinite(v) & (v > 0)).any():
        ax.set_yscale("log")
    else:
        ax.text(0.5, 0.5, "no finite t_f to draw", transform=ax.transAxes, ha="center",
                va="center", fontsize=8, color="0.4")


def _legend(ax, **kwargs) -> None:
    """A legend where something is labelled (none, and no warning, otherwise)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kwargs)


def _signed(iv: S.Interval) -> str:
    if not math.isfinite(iv.value):
        return "–"
    if not (math.isfinite(iv.low) and math.isfinite(iv.high)):
        return f"{iv.value:+.0f}"
    return f"{iv.value:+.0f} [{iv.low:+.0f}, {iv.high:+.0f}]"


class Report:
    def __init__(self, runner):
        self.runner = runner
        self.store = runner.store
        self.out = runner.results / "report"
        self.out.mkdir(parents=True, exist_ok=True)
        self.sections: list[str] = []
        self.figures: list[Path] = []
        self.df = frame(runner)
        self.base_name = runner.baseline_strategy().name
        self.flagged: dict[str, str] = {}
        self.survival_targets: dict[str, str] = {}
        #: what the run found, one line each, beside the paper's (printed at the end of a study)
        self.findings: list[str] = []

    # ---- helpers -------------------------------------------------------------------------------
    def _save(self, fig, name: str) -> str:
        fig.savefig(self.out / f"{name}.png", dpi=110, bbox_inches="tight")
        fig.savefig(self.out / f"{name}.svg", bbox_inches="tight")
        _plt().close(fig)
        self.figures.append(self.out / f"{name}.png")
        return f"{name}.png"

    def _figure(self, name: str, caption: str) -> str:
        alt = name.rsplit(".", 1)[0].replace("_", " ")
        return f"![{alt}]({name})\n\n*Figure: {caption}*\n"

    def _scale_note(self) -> str:
        return f"scale `{self.runner.scale_name}`"

    def _rows(self, study: str, strategy: str | None = None):
        d = self.df[self.df.study == study] if len(self.df) else self.df
        if strategy is not None and len(d):
            d = d[d.strategy == strategy]
        return d

    def _values(self, study, strategy, fit="ours") -> np.ndarray:
        d = self._rows(study, strategy)
        return d[FITS[fit]].to_numpy(float) if len(d) else np.array([])

    def _by_strategy(self, study, fit="ours") -> dict[str, np.ndarray]:
        d = self._rows(study)
        return {s: g.sort_values("evaluation")[FITS[fit]].to_numpy(float)
                for s, g in d.groupby("strategy")} if len(d) else {}

    def _flag(self, study: str) -> None:
        """Flag strategies with an evaluation without a finite t_f (ours), or extrapolated in more
        than half of their evaluations."""
        d = self._rows(study)
        for s, g in d.groupby("strategy") if len(d) else ():
            why = []
            failed = int(g.fit_failed.sum())
            if failed:
                why.append(f"{failed} of {len(g)} evaluations without a finite t_f (fit failed or "
                           "no finds): counted as slower than any finite t_f")
            ex = int(g.extrapolated.sum())
            if 2 * ex > len(g):
                why.append(f"extrapolated in {ex} of {len(g)} evaluations (under half found, or "
                           "λ beyond the trial length)")
            if why:
                self.flagged[s] = "; ".join(why)

    def _baseline_values(self, fit="ours"):
        return self._values("baseline", self.base_name, fit)

    # ---- banner --------------------------------------------------------------------------------
    def banner(self) -> str:
        s, p = self.runner.scale, SCALES["paper"]
        lacks = []
        for key, label in (("evaluations", "E (evaluations per strategy)"),
                           ("trials", "S (trials per evaluation)"),
                           ("networks", "networks per N"), ("ga_runs", "GA runs per N"),
                           ("generations", "GA generations"), ("population", "GA population"),
                           ("ga_trials", "S_e (GA trials per individual)"),
                           ("post_trials", "post-evaluation trials")):
            if getattr(s, key) < getattr(p, key):
                lacks.append(f"{label} {getattr(s, key)} (paper {getattr(p, key)})")
        for key, label in (("sizes", "network sizes"), ("rho", "ρ grid"), ("alpha", "α grid")):
            if set(getattr(s, key)) != set(getattr(p, key)):
                lacks.append(f"{label} {list(getattr(s, key))} (paper {list(getattr(p, key))})")
        if self.runner.overrides:
            lacks.append(f"world overrides {self.runner.overrides}")
        if not lacks:
            return ""
        return ("> **Below paper scale.** This report is at " + self._scale_note() + ". It lacks: "
                + "; ".join(lacks) + ". Its numbers do not have the paper's statistical power: "
                "read the intervals, and do not take a 'similar' as evidence of no difference.\n")

    # ---- baseline ------------------------------------------------------------------------------
    def baseline(self) -> None:
        ours = self._baseline_values("ours")
        if ours.size == 0:
            return
        capped, mle = self._baseline_values("capped"), self._baseline_values("mle")
        d = self._rows("baseline", self.base_name)
        self._flag("baseline")
        self.survival_targets[self.base_name] = "baseline"
        paper = PAPER["lmcrw_t_f"]
        lines = ["| fit | mean t_f [95% CI] | median | sd | n | minus the paper's 988 [95% CI] |",
                 "|---|---|---|---|---|---|"]
        for label, v in (("capped (the paper's)", capped), ("ours", ours), ("MLE", mle)):
            f = v[np.isfinite(v)]
            lines.append(f"| {label} | {S.bootstrap_ci(v).text()} | {np.median(v):.0f} | "
                         f"{f.std(ddof=1) if f.size > 1 else math.nan:.1f} | {f.size} of {v.size} | "
                         f"{_signed(S.bootstrap_ci(v, shift=paper))} |")
        chosen = ("the paper's best" if self.runner.baseline() == PAPER["lmcrw_best"]
                  else "named with --baseline")
        self.findings.append(
            f"baseline {self.base_name}: t_f = {S.bootstrap_ci(capped).text()} s (the authors' "
            f"capped fit, mean of {capped.size} evaluations, bootstrap 95%); the paper: "
            f"{paper:.0f} s")
        self.sections.append(
            f"## Baseline {self.base_name} ({chosen})\n\n" + "\n".join(lines) + "\n\n"
            f"Over {ours.size} evaluations of {int(d.trials.iloc[0])} trials × "
            f"{int(d.robots.iloc[0])} robots; robots that found the target: "
            f"{100 * d.fraction_found.mean():.1f}%; extrapolated evaluations: "
            f"{int(d.extrapolated.sum())}. The paper: {paper:.0f} s (sd {PAPER['lmcrw_sd']}, "
            "20 evaluations, its capped fit). Intervals: bootstrap 95% over evaluations.\n")

    # ---- Fig. 2 --------------------------------------------------------------------------------
    def sweep(self) -> None:
        d = self._rows("lmcrw-sweep")
        if not len(d):
            return
        plt = _plt()
        self._flag("lmcrw-sweep")
        rhos, alphas = sorted(d.rho.unique()), sorted(d.alpha.unique())
        grid = np.full((len(rhos), len(alphas)), np.nan)
        cells = {}
        table = []
        for (rho, alpha), g in d.groupby(["rho", "alpha"]):
            v = g.sort_values("evaluation").t_f_paper_s.to_numpy(float)
            cells[(rho, alpha)] = v
            ci = S.bootstrap_ci(v)
            grid[rhos.index(rho), alphas.index(alpha)] = ci.value
            cap = S.bootstrap_ci(g.capped_t_f_paper_s.to_numpy(float))
            table.append({"rho": rho, "alpha": alpha, "evaluations": len(v),
                          "mean_t_f_paper_s": ci.value, "ci_low_paper_s": ci.low,
                          "ci_high_paper_s": ci.high, "median_t_f_paper_s": float(np.median(v)),
                          "not_finite": int((~np.isfinite(v)).sum()),
                          "capped_mean_t_f_paper_s": cap.value,
                          "fraction_found": float(g.fraction_found.mean())})
        import pandas as pd

        pd.DataFrame(table).to_csv(self.out / "lmcrw_sweep.csv", index=False)
        fig, ax = plt.subplots(figsize=(6, 5))
        cmap = plt.get_cmap("viridis_r")
        finite = grid[np.isfinite(grid)]
        norm = plt.Normalize(finite.min(), finite.max()) if finite.size else plt.Normalize(0, 1)
        im = ax.imshow(grid, origin="lower", cmap=cmap, norm=norm, aspect="auto")
        ax.set_xticks(range(len(alphas)), [f"{a:g}" for a in alphas])
        ax.set_yticks(range(len(rhos)), [f"{r:g}" for r in rhos])
        ax.set_xlabel("α (Lévy exponent of the straight durations)")
        ax.set_ylabel("ρ (turn-angle concentration)")
        bi, bj = np.unravel_index(np.nanargmin(grid), grid.shape)
        for i in range(len(rhos)):
            for j in range(len(alphas)):
                if np.isfinite(grid[i, j]):
                    r, g_, b, _ = cmap(norm(grid[i, j]))
                    light = 0.299 * r + 0.587 * g_ + 0.114 * b > 0.5
                    ax.text(j, i, f"{grid[i, j]:.0f}", ha="center", va="center", fontsize=8,
                            color="black" if light else "white",
                            fontweight="bold" if (i, j) == (bi, bj) else "normal")
        ax.add_patch(plt.Rectangle((bj - 0.5, bi - 0.5), 1, 1, fill=False, ec="red", lw=2.5,
                                   label="best here"))
        pr, pa = PAPER["lmcrw_best"]
        if pr in rhos and pa in alphas:
            ax.add_patch(plt.Rectangle((alphas.index(pa) - 0.42, rhos.index(pr) - 0.42), 0.84,
                                       0.84, fill=False, ec="deepskyblue", ls="--", lw=2,
                                       label="the paper's best (0.75, 1.8)"))
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2, fontsize=8)
        fig.colorbar(im, label="mean t_f (s, our fit)")
        ax.set_title("LMCRW: mean first passage time (cf. paper Fig. 2)")
        name = self._save(fig, "fig2_lmcrw_heatmap")
        best = (rhos[bi], alphas[bj])
        best_ci = S.bootstrap_ci(cells[best])
        capped_best = d[(d.rho == best[0]) & (d.alpha == best[1])].capped_t_f_paper_s.to_numpy(float)
        text = (f"Best (ρ, α) here = ({best[0]:g}, {best[1]:g}): mean t_f {best_ci.text()} s "
                f"(median {np.median(cells[best]):.0f}; capped fit "
                f"{S.bootstrap_ci(capped_best).text()} s, minus the paper's "
                f"{PAPER['lmcrw_t_f']:.0f}: "
                f"{_signed(S.bootstrap_ci(capped_best, shift=PAPER['lmcrw_t_f']))} s). The paper's "
                f"best is (0.75, 1.8) at {PAPER['lmcrw_t_f']:.0f} s.")
        paper_cell = cells.get(PAPER["lmcrw_best"])
        if best == PAPER["lmcrw_best"]:
            text += " Our best cell is the paper's."
        elif paper_cell is not None and min(len(paper_cell), len(cells[best])) >= 3:
            c = S.compare(cells[best], paper_cell)
            pc = S.bootstrap_ci(paper_cell)
            verdict = ("significantly better" if c.decision == "better"
                       else "a **tie**: not significantly better")
            text += (f" The paper's cell here: {pc.text()} s. Best vs the paper's cell: {verdict} "
                     f"({c.test}, p = {c.p_value:.2g}, α = 0.05, one comparison).")
        text += (f" The baseline of every later study stays {self.base_name}"
                 + (" (the paper's)" if self.runner.baseline() == PAPER["lmcrw_best"] else "")
                 + "; name another with `--baseline RHO,ALPHA`.")
        caption = (f"mean t_f over E = {self.runner.scale.evaluations} evaluations of "
                   f"S = {self.runner.scale.trials} trials per cell, our fit, paper's unit; "
                   f"red box: lowest mean; dashed: the paper's best. {self._scale_note()}. "
                   "Paper: Fig. 2.")
        self.sections.append("## LMCRW sweep (Fig. 2)\n\n" + self._figure(name, caption) + "\n"
                             + text + " Table with intervals: `lmcrw_sweep.csv`.\n")

    # ---- Table I / II ----------------------------------------------------------------------------
    def _classify(self, study: str, fit: str):
        samples = self._by_strategy(study, fit)
        base = self._baseline_values(fit)
        if base.size < 3:
            return {}
        samples = {s: v for s, v in samples.items() if v.size >= 3}
        nodes = dict(zip(self._rows(study).strategy, self._rows(study).nodes))
        return S.classify(samples, base, family=lambda s: nodes[s])

    def _class_table(self, study: str, paper_key: str, unit: str):
        """Markdown rows of Table I or II, both fits, the paper's beside them."""
        ours, capped = self._classify(study, "ours"), self._classify(study, "capped")
        d = self._rows(study)
        nodes = dict(zip(d.strategy, d.nodes))
        lines = [f"| N | {unit} | p < (Bonferroni) | capped fit: worse / similar / better % "
                 "(vs the paper) | paper % | ours: worse / similar / better % | flagged |",
                 "|---|---|---|---|---|---|---|"]
        for n in sorted({int(x) for x in d.nodes}):
            mine = {s: c for s, c in ours.items() if nodes[s] == n}
            cap = {s: c for s, c in capped.items() if nodes[s] == n}
            if not mine:
                continue
            flagged = sum(s in self.flagged for s in mine)
            threshold = next(iter(mine.values())).threshold
            lines.append(f"| {n} | {len(mine)} | {threshold:.2g} | {_pct(S.percentages(cap))} | "
                         f"{_paper_pct(PAPER[paper_key].get(n))} | {_pct(S.percentages(mine))} | "
                         f"{flagged} |")
        return lines, ours, capped

    def _class_finding(self, capped: dict, paper_key: str, what: str) -> str:
        """'N = 20: 65 [41, 85] / 30 [12, 54] / 5 [0, 25] of 20 networks (the paper: 65 / 33 /
        2)' for every N, joined by '; '."""
        nodes = dict(zip(self._rows("rbn" if paper_key == "table1" else "evolve").strategy,
                         self._rows("rbn" if paper_key == "table1" else "evolve").nodes))
        parts = []
        for n in sorted({int(nodes[s]) for s in capped}):
            mine = [c for s, c in capped.items() if int(nodes[s]) == n]
            cells = []
            for decision in ("worse", "similar", "better"):
                k = sum(c.decision == decision for c in mine)
                low, high = S.percentage_ci(k, len(mine))
                cells.append(f"{100 * k / len(mine):.0f} [{low:.0f}, {high:.0f}]")
            parts.append(f"N = {n}: " + " / ".join(cells) + f" of {len(mine)} {what} (the paper: "
                         f"{_paper_pct(PAPER[paper_key].get(n))})")
        return "; ".join(parts) if parts else "no network compared"

    # ---- Fig. 3 / Table I --------------------------------------------------------------------
    def _box_panels(self, groups: list[tuple[str, dict]], title: str, name: str):
        """Two panels (capped fit, ours) of boxes: groups is [(label, {fit: values})]; non-finite
        values are counted under the label."""
        plt = _plt()
        fig, axes = plt.subplots(1, 2, figsize=(max(7, 1.2 * len(groups) + 3), 4.2), sharey=True)
        base_med = {f: np.median(self._baseline_values(f)) for f in ("capped", "ours")}
        for ax, fit in zip(axes, ("capped", "ours")):
            data, labels = [], []
            for label, values in groups:
                v = values[fit]
                f = v[np.isfinite(v)]
                data.append(f if f.size else [np.nan])
                bad = v.size - f.size
                labels.append(f"{label}\nn={v.size}" + (f"\n{bad} no fit" if bad else ""))
            ax.boxplot(data, positions=range(len(groups)), widths=0.6)
            ax.set_xticks(range(len(groups)), labels, fontsize=7)
            if np.isfinite(base_med[fit]) and base_med[fit] > 0:
                ax.axhline(base_med[fit], ls="--", color="k", lw=1,
                           label=f"{self.base_name} median")
            _log_y(ax, [x for d in data for x in np.ravel(d)] + [base_med[fit]])
            ax.set_title("the authors' capped fit (as the paper)" if fit == "capped"
                         else "our fit (unbounded)", fontsize=9)
            _legend(ax, fontsize=7, loc="best")
        axes[0].set_ylabel("t_f per evaluation (s)")
        fig.suptitle(title)
        return self._save(fig, name)

    def rbn(self) -> None:
        d = self._rows("rbn")
        if not len(d) or self._baseline_values().size < 3:
            return
        self._flag("rbn")
        sizes = sorted({int(x) for x in d.nodes})
        base = {f: self._baseline_values(f) for f in ("capped", "ours")}
        groups = [("LMCRW", base)] + [
            (f"N={n}", {f: d[d.nodes == n][FITS[f]].to_numpy(float) for f in ("capped", "ours")})
            for n in sizes]
        name = self._box_panels(groups, "RBNs: every per-evaluation t_f, pooled per N (Fig. 3)",
                                "fig3_rbn_boxplots")
        caption = (f"boxes of all per-evaluation t_f of the RBNs of one N ({self.runner.scale.networks}"
                   f" networks × E = {self.runner.scale.evaluations}), and the baseline "
                   f"{self.base_name}'s; dashed: its median; log y; left the capped fit (the "
                   f"paper's), right ours; values without a finite t_f are counted under the box. "
                   f"{self._scale_note()}. Paper: Fig. 3.")
        lines, ours, capped = self._class_table("rbn", "table1", "networks")
        self.findings.append("Table I (RBNs against the baseline, capped fit, worse / similar / "
                             "better %, Clopper-Pearson 95%): " + self._class_finding(
                                 capped, "table1", "networks"))
        means = ["| N | fit | mean of network means [95% CI] | median | paper mean (sd) | "
                 "minus the paper's mean [95% CI] |", "|---|---|---|---|---|---|"]
        nodes_of = dict(zip(d.strategy, d.nodes.astype(int)))
        by_fit = {fit: self._by_strategy("rbn", fit) for fit in ("capped", "ours")}
        for n in sizes:
            for fit in ("capped", "ours"):
                per_net = np.array([np.mean(v) if np.isfinite(v).all() else math.inf
                                    for s, v in by_fit[fit].items() if nodes_of[s] == n])
                paper = PAPER["rbn_mean"].get(n)
                ci = S.bootstrap_ci(per_net)
                diff = S.bootstrap_ci(per_net, shift=paper) if paper else None
                bad = int((~np.isfinite(per_net)).sum())
                med = np.median(per_net) if per_net.size else math.nan
                means.append(f"| {n} | {fit} | {ci.text()}" + (f" ({bad} without a finite mean "
                                                                  "left out)" if bad else "")
                             + f" | {med:.0f} | ".replace("inf", "no finite value")
                             + (f"{paper:.0f} ({PAPER['rbn_sd'][n]:.0f})" if paper else "–")
                             + f" | {_signed(diff) if diff else '–'} |")
        self._per_n_best("rbn")
        self.sections.append(
            "## Random Boolean networks (Fig. 3, Table I)\n\n" + self._figure(name, caption) + "\n"
            f"**Table I.** Each network's E values of t_f against the baseline {self.base_name} "
            "(Shapiro–Wilk, then t-test or Mann–Whitney U), α = 0.05 with Bonferroni over the "
            "networks of one N (the paper: 100 networks, p < 0.0005). Every network counts: one "
            "with an evaluation without a finite t_f goes to the rank test with that value last, "
            "one with none is 'worse'; 'flagged' counts them and the extrapolated ones. The capped "
            "column is the one to set beside the paper's; ours is what we conclude.\n\n"
            + "\n".join(lines) + "\n\nPer-N means (a network's mean over its evaluations; "
            "bootstrap 95% over networks; the paper's means and sd are over its 100 networks):\n\n"
            + "\n".join(means) + "\n")

    def _per_n_best(self, study: str) -> None:
        d = self._rows(study)
        for n, g in d.groupby("nodes"):
            m = g.groupby("strategy").t_f_paper_s.mean()
            if len(m):
                self.survival_targets[m.idxmin()] = f"best {'RBN' if study == 'rbn' else 'EBN'}"

    # ---- evolution, Fig. 4, Table II -------------------------------------------------------------
    def evolution_plot(self) -> str | None:
        from matplotlib.ticker import MaxNLocator

        from kilobot_sim.evolution import Checkpoint, never_found

        paths = sorted((self.runner.results / "evolve").glob("*.jsonl"))
        if not paths:
            return None
        plt = _plt()
        per = self.runner.cfg.paper_s_per_s
        fig, ax = plt.subplots(figsize=(7, 4.2))
        for k, path in enumerate(paths):
            gens = Checkpoint(path).generations()
            if not gens:
                continue
            color = f"C{k % 10}"
            g = [x["generation"] for x in gens]
            pops = [np.asarray(x["t_f"], float) for x in gens]
            # never found: no point
            pops = [np.where(never_found(p), np.nan, p * per) for p in pops]
            ax.plot(g, [np.nanmin(p) if np.isfinite(p).any() else np.nan for p in pops], "-o",
                    color=color, ms=3, label=f"{path.stem}: population best")
            ax.plot(g, [np.nanmedian(p) if np.isfinite(p).any() else np.nan for p in pops], ":",
                    color=color, label=f"{path.stem}: population median")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_xlabel("generation")
        ax.set_ylabel(f"t_f on S_e = {self.runner.scale.ga_trials} trials (s)")
        _log_y(ax, [y for line in ax.get_lines() for y in np.ravel(line.get_ydata())])
        ax.set_title("Evolution: population best and median per generation")
        ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1))
        return self._save(fig, "evolution_fitness")

    def evolve(self) -> None:
        d = self._rows("evolve")
        if not len(d) or self._baseline_values().size < 3:
            return
        self._flag("evolve")
        evo = self.evolution_plot()
        sizes = sorted({int(x) for x in d.nodes})
        r = self._rows("rbn")
        groups = []
        for n in sizes:
            if len(r) and (r.nodes == n).any():
                groups.append((f"RBN N={n}", {f: r[r.nodes == n][FITS[f]].to_numpy(float)
                                              for f in ("capped", "ours")}))
            for s, g in d[d.nodes == n].groupby("strategy"):
                groups.append((f"EBN N={n}\nrun {int(g.run.iloc[0])}",
                               {f: g[FITS[f]].to_numpy(float) for f in ("capped", "ours")}))
        box = self._box_panels(groups, "RBNs and each EBN run (Fig. 4)", "fig4_rbn_vs_ebn")
        lines, ours, capped = self._class_table("evolve", "table2", "runs")
        runs = ["| EBN | capped mean t_f [95% CI] | ours: mean [95% CI] | median | decision "
                "(capped / ours) | found % |", "|---|---|---|---|---|---|"]
        best_name, best_mean = None, math.inf
        for s, g in d.groupby("strategy"):
            cv, ov = g.capped_t_f_paper_s.to_numpy(float), g.t_f_paper_s.to_numpy(float)
            ci = S.bootstrap_ci(cv)
            if ci.value < best_mean:
                best_name, best_mean = s, ci.value
            runs.append(f"| {s} | {ci.text()} | {S.bootstrap_ci(ov).text()} | "
                        f"{np.median(ov):.0f} | {capped[s].decision if s in capped else '–'} / "
                        f"{ours[s].decision if s in ours else '–'} | "
                        f"{100 * g.fraction_found.mean():.0f} |")
        self._per_n_best("evolve")
        best_text = ""
        if best_name is not None:
            v = d[d.strategy == best_name].capped_t_f_paper_s.to_numpy(float)
            c = capped.get(best_name)
            verdict = (f"{c.decision} {'to' if c.decision == 'similar' else 'than'} the "
                       f"baseline (p = {c.p_value:.2g}, threshold {c.threshold:.2g})" if c
                       else "not compared (too few evaluations)")
            self.findings.append(
                f"best EBN {best_name}: post-evaluated t_f = {S.bootstrap_ci(v).text()} s "
                f"(capped fit, {v.size} evaluations of {self.runner.scale.post_trials} trials), "
                f"{verdict}; the paper's best EBN: {PAPER['ebn_t_f']:.0f} s, better than its baseline")
            v = d[d.strategy == best_name].capped_t_f_paper_s.to_numpy(float)
            best_text = (f"\n\nBest EBN (capped fit): {best_name}, {S.bootstrap_ci(v).text()} s; "
                         f"minus the paper's best (N = 20, {PAPER['ebn_t_f']:.0f} s, sd "
                         f"{PAPER['ebn_sd']}): {_signed(S.bootstrap_ci(v, shift=PAPER['ebn_t_f']))} s.")
        evo_part = ""
        if evo:
            evo_part = self._figure(evo, (
                f"per generation, the population's best and median t_f on its S_e = "
                f"{self.runner.scale.ga_trials} trials (a new trial set each generation, so the "
                f"values of two generations are not of the same trials: no best-so-far line); "
                f"population {self.runner.scale.population}, "
                f"{self.runner.scale.generations} generations; our fit, paper's unit. "
                f"{self._scale_note()}. Paper: the GA of Sec. II-D (no published curve).")) + "\n"
        caption = (f"boxes of per-evaluation t_f: the RBNs of that N pooled, and one box per EBN "
                   f"run (E = {self.runner.scale.evaluations} post-evaluations of "
                   f"{self.runner.scale.post_trials} trials); dashed: the baseline's median; left "
                   f"capped fit, right ours. {self._scale_note()}. Paper: Fig. 4.")
        self.sections.append(
            "## Evolved Boolean networks (Table II, Fig. 4)\n\n" + evo_part
            + self._figure(box, caption) + "\n"
            "**Table II.** Each run's best network against the baseline, Bonferroni over the runs "
            "of one N (the paper: 6 runs, p < 0.0083).\n\n" + "\n".join(lines) + "\n\n"
            + "\n".join(runs) + best_text + "\n")

    # ---- Fig. 5, Fig. 6 ------------------------------------------------------------------------
    def behaviour(self) -> None:
        rows = self.store.units("behaviour")
        if not rows:
            return
        plt = _plt()
        beh = {u["strategy"]: u["result"] for u in rows}
        pts = []  # (kind, N, delta, d_bar, mean t_f)
        for study, kind in (("rbn", "RBN"), ("evolve", "EBN")):
            d = self._rows(study)
            for s, g in d.groupby("strategy") if len(d) else ():
                v = g.t_f_paper_s.to_numpy(float)
                pts.append((kind, int(g.nodes.iloc[0]), float(g.delta.iloc[0]),
                            float(g.d_bar_kilo_ticks.iloc[0]),
                            float(v.mean()) if np.isfinite(v).all() else math.inf))
        if not pts:
            return
        sizes = sorted({p[1] for p in pts})
        # up to four sizes across; each size a column of two panels (Δ above, D̄ below)
        cols = min(4, len(sizes))
        blocks = math.ceil(len(sizes) / cols)
        fig, axes = plt.subplots(2 * blocks, cols, figsize=(3.8 * cols + 0.5, 3.7 * 2 * blocks),
                                 squeeze=False)
        for i in range(len(sizes), blocks * cols):
            for row in range(2):
                axes[2 * (i // cols) + row, i % cols].set_visible(False)
        table = ["| N | networks | regressor | correlation (log t_f) |", "|---|---|---|---|"]
        for i, n in enumerate(sizes):
            col = i % cols
            for row, (idx, label) in enumerate(((2, "Δ (sensitivity to a one-bit flip)"),
                                                (3, "D̄ (Kilobot ticks, in the trials)"))):
                ax = axes[2 * (i // cols) + row, col]
                texts, drawn = [], []
                for kind, marker in (("RBN", "o"), ("EBN", "^")):
                    sel = [p for p in pts if p[1] == n and p[0] == kind]
                    if not sel:
                        continue
                    x = np.array([p[idx] for p in sel])
                    t = np.array([p[4] for p in sel])
                    ok = np.isfinite(t)
                    ax.scatter(x[ok], t[ok], marker=marker, s=16, label=f"{kind} ({ok.sum()})")
                    drawn.extend(t[ok].tolist())
                    if (~ok).any():
                        texts.append(f"{kind}: {(~ok).sum()} without finite t_f, not drawn")
                    c = S.correlate(x, t)
                    if c is not None:
                        xs = np.linspace(x[ok].min(), x[ok].max(), 20)
                        ax.plot(xs, 10 ** (c.intercept + c.slope * xs), lw=1)
                        texts.append(f"{kind}: r={c.pearson_r:.2f} p={c.pearson_p:.2g}, "
                                     f"ρs={c.spearman_rho:.2f} p={c.spearman_p:.2g}, n={c.n}")
                        table.append(f"| {n} | {kind} | {label.split(' ')[0]} | {c.text()} |")
                _log_y(ax, drawn)
                ax.set_xlabel(label, fontsize=8)
                if col == 0:
                    ax.set_ylabel("mean t_f (s, our fit)")
                ax.set_title("\n".join([f"N = {n}", *texts]), fontsize=7)
                _legend(ax, fontsize=6, loc="upper right")
        fig.suptitle("t_f against chaos Δ (upper panel of each N) and mean straight duration D̄ "
                     "(lower) (Fig. 5)")
        fig.tight_layout()
        name = self._save(fig, "fig5_regressions")
        caption = ("each network's mean t_f over its evaluations (our fit, log y) against its Δ "
                   "(chaos runs of " f"{self.runner.scale.chaos_samples} states × "
                   f"{self.runner.scale.chaos_steps} steps) and against D̄, the mean straight "
                   "duration its robots decided in the exploration trials; lines: least squares "
                   "of log t_f, drawn in the plotted space; r: Pearson on log t_f, ρs: Spearman. "
                   f"{self._scale_note()}. Paper: Fig. 5.")
        raster = self._raster(beh)
        self.sections.append("## Behaviour (Fig. 5, Fig. 6)\n\n" + self._figure(name, caption)
                             + "\n" + "\n".join(table) + "\n" + (raster or ""))

    def _raster(self, beh: dict) -> str | None:
        from matplotlib.colors import ListedColormap
        from matplotlib.patches import Patch

        plt = _plt()
        nets = []
        for study, kind in (("rbn", "RBN"), ("evolve", "EBN")):
            d = self._rows(study)
            if not len(d):
                continue
            sizes = sorted({int(x) for x in d.nodes})
            # the paper shows N = 20 and 30; other sizes fill in, largest first
            pick = [n for n in sizes if n in (20, 30)]
            pick += [n for n in sorted(sizes, reverse=True) if n not in pick][:2 - len(pick)]
            pick.sort()
            for n in pick:
                m = d[d.nodes == n].groupby("strategy").t_f_paper_s.mean()
                best = self.store.units(study, m.idxmin())[0]["parameters"]
                nets.append((f"best {kind} N={n}", best.name, self.runner.network(best),
                             beh.get(best.behaviour_key, {})))
        if not nets:
            return None
        steps = 60
        fig, axes = plt.subplots(1, len(nets), figsize=(3.1 * len(nets), 5.6), squeeze=False,
                                 constrained_layout=True)
        cmap = ListedColormap(["white", "0.55"])
        for ax, (label, strategy, net, b) in zip(axes[0], nets):
            state = np.random.default_rng(0).integers(0, 2, net.n_nodes).astype(np.uint8)
            seen, rows, attractor = {}, [], None
            for t in range(100_000):
                key = state.tobytes()
                if key in seen:
                    attractor = t - seen[key]
                    break
                seen[key] = t
                if t < steps:
                    rows.append(state.copy())
                state = net.step(state)
            while len(rows) < steps:
                rows.append(state.copy())
                state = net.step(state)
            ax.imshow(np.array(rows), aspect="auto", cmap=cmap, vmin=0, vmax=1,
                      interpolation="nearest")
            ax.set_xlabel("node")
            ax.set_ylabel("network step (one per decision)")
            dbar = b.get("mean_straight_kilo_ticks")
            ax.set_title(f"{label}\nΔ = {b.get('delta', math.nan):.3f}, D̄ = "
                         f"{dbar if dbar is None else f'{dbar:.0f}'} kt\nattractor length "
                         f"{attractor if attractor else '> 100000'}", fontsize=8)
        fig.legend(handles=[Patch(fc="white", ec="k", label="0"), Patch(fc="0.55", ec="k", label="1")],
                   loc="lower center", ncol=2, bbox_to_anchor=(0.5, -0.04), fontsize=8,
                   title="node state", title_fontsize=8)
        fig.suptitle("Node activation over time (Fig. 6)")
        name = self._save(fig, "fig6_activation_raster")
        caption = (f"the first {steps} synchronous steps of the best RBN and best EBN (lowest mean "
                   "t_f, our fit) from one random initial state; nodes across, time down; white 0, "
                   "grey 1; Δ and D̄ as in Fig. 5; attractor length: the period the state sequence "
                   f"enters from that state. {self._scale_note()}. Paper: Fig. 6.")
        return "\n" + self._figure(name, caption)

    # ---- survival ------------------------------------------------------------------------------
    def survival(self) -> None:
        from kilobot_sim.studies.runner import records_of
        from kilobot_sim.survival import FirstPassageFit
        from kilobot_sim.survival_plot import draw_panel

        for s in self.flagged:
            self.survival_targets.setdefault(s, "flagged")
        targets = list(self.survival_targets.items())
        if not targets:
            return
        plt = _plt()
        limit = 24
        shown = targets[:limit]
        cols = min(3, len(shown))  # three across stay legible at the page's width
        rows = math.ceil(len(shown) / cols)
        fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.0 * rows), squeeze=False)
        study_of = dict(zip(self.df.strategy, self.df.study))
        for ax, (strategy, why) in zip(axes.ravel(), shown):
            study = "baseline" if why == "baseline" else study_of[strategy]
            units = self.store.units(study, strategy)
            params = units[0]["parameters"]
            recs = [records_of(u["result"], self.runner.cfg) for u in units]
            times = np.concatenate([r.first_passage_kilo_ticks().ravel() for r in recs]) / 32.0
            found = np.concatenate([r.found.ravel() for r in recs])
            horizon = (recs[0].n_steps * recs[0].kilo_ticks_per_step[0]
                       // recs[0].kilo_ticks_per_step[1]) / 32.0
            fit = FirstPassageFit(mle=False, kilo_ticks_per_unit=32.0).fit(times, found, horizon)
            paper = PAPER["lmcrw_t_f"] if params == Strategy.lmcrw(*PAPER["lmcrw_best"]) else None
            if (params.kind == "ebn" and params.nodes == PAPER["ebn_best_n"]
                    and why.startswith("best")):
                paper = PAPER["ebn_t_f"]
            draw_panel(ax, fit, f"{strategy} ({why})", paper, fontsize=8)
        for ax in axes.ravel()[len(shown):]:
            ax.set_visible(False)
        fig.suptitle("Survival: cumulative fraction of robots that found the target")
        fig.tight_layout()
        name = self._save(fig, "survival")
        rest = targets[limit:]
        caption = ("per strategy, the Kaplan–Meier CDF of all its robots' first passage times "
                   "pooled over its evaluations, with its 95% band (Greenwood), both Weibull fits "
                   "of that pooled sample (ours solid, the authors' capped fit dashed), the trial "
                   "length T (dotted red) and the paper's t_f where it published one (green): the "
                   "baseline, the best RBN and EBN per N, and every flagged strategy. "
                   f"{self._scale_note()}. Paper: none (its Sec. II-C method).")
        self.sections.append("## Survival curves\n\n" + self._figure(name, caption)
                             + (f"\nNot drawn (over {limit} panels): "
                                + ", ".join(s for s, _ in rest) + ".\n" if rest else ""))

    def flagged_section(self) -> None:
        if not self.flagged:
            return
        lines = ["| strategy | why |", "|---|---|"] + [f"| {s} | {w} |"
                                                      for s, w in sorted(self.flagged.items())]
        self.sections.append("## Flagged strategies\n\nCounted in every table and figure, never "
                             "dropped:\n\n" + "\n".join(lines) + "\n")

    # ---- assemble ------------------------------------------------------------------------------
    def write(self) -> Path:
        for part in (self.baseline, self.sweep, self.rbn, self.evolve, self.behaviour,
                     self.survival, self.flagged_section):
            part()
        r = self.runner
        counts = r.store.counts()
        parts = ", ".join(f"{v} {k}" for k, v in counts.items() if v)
        second = (f"under this profile a simulated second is {r.cfg.kilo_ticks_per_s}/32 of one"
                  if r.cfg.kilo_ticks_per_s != 32 else "under this profile the same as a simulated "
                  "second")
        head = (f"# Kilobot exploration strategies: results\n\n"
                f"This report covers {sum(counts.values())} units of work ({parts}), run under "
                f"the `{r.profile}` profile at {self._scale_note()} with seed {r.seed} and code "
                f"{r.version}.\n\n"
                f"**Units.** t_f and λ are in s, the paper's unit (Kilobot ticks / 32; {second}); "
                "straight durations (D̄) are in Kilobot ticks (32 per s).\n\n"
                f"**Fits.** Three per evaluation: {FIT_LABEL['ours']}; {FIT_LABEL['capped']}, "
                "used wherever our numbers stand beside the paper's (its numbers come from it); "
                f"and the {FIT_LABEL['mle']}. A t_f is 'extrapolated' when fewer than half the "
                "robots found the target or λ lies beyond the trial length. Intervals are "
                "bootstrap 95% (BCa).\n")
        toc = "**Contents:** " + " · ".join(
            f"[{title}](#{slug(title)})" for title in
            (s.split("\n", 1)[0][3:] for s in self.sections if s.startswith("## "))) + "\n"
        banner = self.banner()
        md = "\n".join([head, banner, toc, *self.sections])
        (self.out / "report.md").write_text(md)
        html = md
        for path in self.figures:
            data = base64.b64encode(path.read_bytes()).decode()
            html = html.replace(f"]({path.name})", f"](data:image/png;base64,{data})")
        (self.out / "report.html").write_text(markdown_to_html(html))
        return self.out / "report.html"


def slug(title: str) -> str:
    """A heading's anchor, as GitHub makes it: lower case, punctuation dropped, spaces to '-'."""
    import re

    return re.sub(r"[^\w\- ]", "", title.strip().lower()).replace(" ", "-")


#: the page's style: tables scroll rather than wrap their cells; figures open full size on click
_STYLE = (
    "body{font-family:sans-serif;max-width:72em;margin:auto;padding:0 1em;line-height:1.4}"
    "table{border-collapse:collapse;margin:1em 0;display:block;overflow-x:auto;max-width:100%}"
    "td,th{border:1px solid #999;padding:2px 6px;white-space:nowrap}"
    "img{max-width:100%;cursor:zoom-in}"
    "img.full{position:fixed;inset:0;width:100vw;height:100vh;max-width:none;object-fit:contain;"
    "background:rgba(255,255,255,.97);z-index:9;cursor:zoom-out}"
    "blockquote{background:#fff3cd;border-left:4px solid #e0a800;margin:1em 0;padding:.5em 1em}"
    "code{background:#eee}")
_ZOOM = ("<script>document.addEventListener('click',function(e){var i=e.target;"
         "if(i.tagName==='IMG'){i.classList.toggle('full');}});"
         "document.addEventListener('keydown',function(e){if(e.key==='Escape'){"
         "document.querySelectorAll('img.full').forEach(function(i){i.classList.remove('full')})}});"
         "</script>")


def markdown_to_html(md: str) -> str:
    """CommonMark with tables (markdown-it-py), in a small self-contained page: headings carry
    the anchors of the Markdown's table of contents, a click on a figure shows it full size."""
    from markdown_it import MarkdownIt

    parser = MarkdownIt("commonmark", {"html": False}).enable("table")
    tokens = parser.parse(md)
    for i, tok in enumerate(tokens):
        if tok.type == "heading_open":
            tok.attrSet("id", slug(tokens[i + 1].content))
        if tok.type == "inline":
            for child in tok.children or ():
                if child.type == "image":
                    child.attrSet("title", "click for full size")
    body = parser.renderer.render(tokens, parser.options, {})
    return ("<!doctype html><meta charset='utf-8'><title>Kilobot report</title>"
            f"<style>{_STYLE}</style>\n" + body + _ZOOM + "\n")
