"""The report: every figure and table of what has been run, beside the paper's published values.

Writes report.md and a self-contained report.html (figures embedded) plus the PNGs and CSVs in
the results folder's report/ directory.
"""
from __future__ import annotations

import base64
import csv
import json
import math
from pathlib import Path

import numpy as np

from kilobot_sim.studies.stats import classify, percentages
from kilobot_sim.studies.runner import PAPER, _parse_strategy


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


_UNIT = [1.0]  # times are shown in the paper's unit: kilo-ticks / 32 (x 31/32 under argos)


def _means_by_strategy(rows) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {}
    for r in rows:
        out.setdefault(r["strategy"], []).append(
            r["t_f"] * _UNIT[0] if r["t_f"] is not None else math.inf)
    return out


def _finite(values):
    v = np.asarray(values, float)
    return v[np.isfinite(v)]


def _classify_by_size(by_n, sizes, base):
    """Every strategy with 3+ values against the baseline, Bonferroni over all of them:
    ({N: worse/similar/better percentages}, number of comparisons)."""
    samples = {s: _finite(v) for n in sizes for s, v in by_n[n].items() if _finite(v).size >= 3}
    table = classify(samples, base)
    per_size = {n: percentages({s: c for s, c in table.items() if _parse_strategy(s)[0] == n})
                for n in sizes}
    return per_size, len(samples)


class Report:
    def __init__(self, runner):
        self.runner = runner
        self.store = runner.store
        self.out = runner.results / "report"
        self.out.mkdir(parents=True, exist_ok=True)
        self.sections: list[str] = []
        self.figures: list[Path] = []
        _UNIT[0] = runner.cfg.kilo_ticks_per_s / 32.0

    def _save(self, fig, name: str) -> str:
        path = self.out / name
        fig.savefig(path, dpi=110, bbox_inches="tight")
        _plt().close(fig)
        self.figures.append(path)
        return name

    def _diff(self, ours: float, paper: float) -> str:
        return f"{ours:.0f} vs the paper's {paper:.0f} ({100 * (ours - paper) / paper:+.1f}%)"

    # ---- sections ------------------------------------------------------------------------------
    def sweep(self) -> None:
        rows = self.store.units("lmcrw-sweep")
        if not rows:
            return
        plt = _plt()
        means = _means_by_strategy(rows)
        rhos = sorted({float(s[6:-1].split(",")[0]) for s in means})
        alphas = sorted({float(s[6:-1].split(",")[1]) for s in means})
        grid = np.full((len(rhos), len(alphas)), np.nan)
        with open(self.out / "lmcrw_sweep.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["rho", "alpha", "evaluations", "mean_t_f_s", "sd_t_f_s"])
            for s, v in sorted(means.items()):
                rho, alpha = (float(x) for x in s[6:-1].split(","))
                f = _finite(v)
                grid[rhos.index(rho), alphas.index(alpha)] = f.mean() if f.size else np.nan
                w.writerow([rho, alpha, len(v), f.mean() if f.size else "", f.std(ddof=1) if f.size > 1 else ""])
        fig, ax = plt.subplots(figsize=(5.5, 4.5))
        im = ax.imshow(grid, origin="lower", cmap="viridis_r", aspect="auto")
        ax.set_xticks(range(len(alphas)), [f"{a:g}" for a in alphas])
        ax.set_yticks(range(len(rhos)), [f"{r:g}" for r in rhos])
        ax.set_xlabel("α (step-length stability)")
        ax.set_ylabel("ρ (turn concentration)")
        for i in range(len(rhos)):
            for j in range(len(alphas)):
                if np.isfinite(grid[i, j]):
                    ax.text(j, i, f"{grid[i, j]:.0f}", ha="center", va="center", fontsize=7,
                            color="white")
        fig.colorbar(im, label="mean t_f (s)")
        ax.set_title("LMCRW: mean first passage time (Fig. 2)")
        name = self._save(fig, "fig2_lmcrw_heatmap.png")
        i, j = np.unravel_index(np.nanargmin(grid), grid.shape)
        self.sections.append(
            f"## LMCRW sweep (Fig. 2)\n\n![]({name})\n\nBest (ρ, α) = ({rhos[i]:g}, {alphas[j]:g}) "
            f"with mean t_f = {grid[i, j]:.0f} s; the paper's best is (0.75, 1.8) at "
            f"{PAPER['lmcrw_t_f']:.0f} s (sd {PAPER['lmcrw_sd']}). Ours: "
            f"{self._diff(grid[i, j], PAPER['lmcrw_t_f'])}. Table: `lmcrw_sweep.csv`.\n")

    def _baseline(self):
        rows = self.store.units("baseline")
        return _finite([r["t_f"] * _UNIT[0] if r["t_f"] is not None else math.inf for r in rows]), \
            (rows[0]["strategy"] if rows else "")

    def baseline(self) -> None:
        base, name = self._baseline()
        if base.size == 0:
            return
        self.sections.append(
            f"## Baseline {name}\n\nt_f = {base.mean():.0f} s (sd {base.std(ddof=1) if base.size > 1 else 0:.1f} "
            f"over {base.size} evaluations); paper: {PAPER['lmcrw_t_f']:.0f} s (sd {PAPER['lmcrw_sd']}). "
            f"Ours: {self._diff(base.mean(), PAPER['lmcrw_t_f'])}.\n")

    def _grouped(self, study):
        by_n: dict[int, dict[str, list[float]]] = {}
        for s, v in _means_by_strategy(self.store.units(study)).items():
            n, _ = _parse_strategy(s)
            by_n.setdefault(n, {})[s] = v
        return by_n

    def rbn(self) -> None:
        by_n = self._grouped("rbn")
        base, base_name = self._baseline()
        if not by_n or base.size < 3:
            return
        plt = _plt()
        sizes = sorted(by_n)
        fig, ax = plt.subplots(figsize=(6, 4))
        data = [[np.mean(_finite(v)) if _finite(v).size else np.nan for v in by_n[n].values()]
                for n in sizes]
        ax.boxplot([_finite(d) for d in data], positions=range(len(sizes)))
        ax.set_xticks(range(len(sizes)), [str(n) for n in sizes])
        ax.axhline(np.median(base), ls="--", color="k", label=f"{base_name} median")
        ax.set_yscale("log")
        ax.set_xlabel("network size N")
        ax.set_ylabel("mean t_f per network (s)")
        ax.set_title("RBNs by size (Fig. 3)")
        ax.legend()
        name = self._save(fig, "fig3_rbn_boxplots.png")
        per_size, compared = _classify_by_size(by_n, sizes, base)
        threshold = 0.05 / max(compared, 1)
        lines = ["| N | networks | worse % | similar % | better % | mean t_f (s) | median t_f (s) | paper mean (s) |",
                 "|---|---|---|---|---|---|---|---|"]
        for n, d in zip(sizes, data):
            pc = per_size[n]
            paper = PAPER["rbn_mean"].get(n)
            lines.append(f"| {n} | {len(by_n[n])} | {pc['worse']:.0f} | {pc['similar']:.0f} | "
                         f"{pc['better']:.0f} | {np.nanmean(d):.0f} | {np.nanmedian(d):.0f} | "
                         f"{'' if paper is None else f'{paper:.0f} ({100 * (np.nanmean(d) - paper) / paper:+.0f}%)'} |")
        self.sections.append(
            f"## Random Boolean networks (Fig. 3, Table I)\n\n![]({name})\n\n"
            f"Each network's E values of t_f against the baseline {base_name} "
            f"(Shapiro–Wilk, then t-test or Mann–Whitney U), α = 0.05 with Bonferroni over "
            f"{compared} comparisons: p < {threshold:.2g}.\n\n" + "\n".join(lines) + "\n")
        self.rbn_means = {n: d for n, d in zip(sizes, data)}

    def evolve(self) -> None:
        by_n = self._grouped("evolve")
        base, base_name = self._baseline()
        ck_dir = self.runner.results / "evolve"
        if not by_n or base.size < 3:
            return
        plt = _plt()
        fig, ax = plt.subplots(figsize=(6, 4))
        for path in sorted(ck_dir.glob("*.jsonl")):
            gens = [json.loads(x) for x in path.read_text().splitlines()[1:]]
            ax.plot([g["generation"] for g in gens], [g["best_t_f"] * _UNIT[0] for g in gens],
                    marker="o", label=path.stem)
        ax.set_xlabel("generation")
        ax.set_ylabel("best t_f on S_e trials (s)")
        ax.set_yscale("log")
        ax.set_title("Evolution: best fitness per generation")
        ax.legend(fontsize=7)
        fit_name = self._save(fig, "evolution_fitness.png")
        sizes = sorted(by_n)
        fig, ax = plt.subplots(figsize=(6, 4))
        rbn = getattr(self, "rbn_means", {})
        for k, n in enumerate(sizes):
            ebn = [np.mean(_finite(v)) for v in by_n[n].values() if _finite(v).size]
            if n in rbn:
                ax.boxplot([_finite(rbn[n])], positions=[3 * k], widths=0.8)
            ax.boxplot([ebn], positions=[3 * k + 1], widths=0.8)
        ax.set_xticks([3 * k + 0.5 for k in range(len(sizes))], [f"N={n}\nRBN | EBN" for n in sizes])
        ax.axhline(np.median(base), ls="--", color="k", label=f"{base_name} median")
        ax.set_yscale("log")
        ax.set_ylabel("t_f (s)")
        ax.set_title("RBN vs EBN (Fig. 4)")
        ax.legend()
        box_name = self._save(fig, "fig4_rbn_vs_ebn.png")
        per_size, _ = _classify_by_size(by_n, sizes, base)
        lines = ["| N | runs | worse % | similar % | better % | best mean t_f (s) |", "|---|---|---|---|---|---|"]
        best_overall = math.inf
        for n in sizes:
            pc = per_size[n]
            best = min((np.mean(_finite(v)) for v in by_n[n].values() if _finite(v).size), default=math.nan)
            best_overall = min(best_overall, best)
            lines.append(f"| {n} | {len(by_n[n])} | {pc['worse']:.0f} | {pc['similar']:.0f} | "
                         f"{pc['better']:.0f} | {best:.0f} |")
        self.sections.append(
            f"## Evolved Boolean networks (Table II, Fig. 4)\n\n![]({fit_name})\n\n![]({box_name})\n\n"
            + "\n".join(lines) + f"\n\nBest EBN: {self._diff(best_overall, PAPER['ebn_t_f'])} "
            f"(paper: N = 20, sd {PAPER['ebn_sd']}).\n")

    def behaviour(self) -> None:
        rows = self.store.units("behaviour")
        if not rows:
            return
        from scipy import stats

        plt = _plt()
        rbn_tf = {f"rbn/N={n}/m={m}": np.mean(_finite(v))
                  for s, v in _means_by_strategy(self.store.units("rbn")).items()
                  for n, m in [_parse_strategy(s)] if _finite(v).size}
        pts = [(r["result"]["nodes"], r["result"]["delta"], r["result"]["mean_straight_kilo_ticks"],
                rbn_tf[r["strategy"]]) for r in rows if r["strategy"] in rbn_tf]
        if len(pts) < 3:
            return
        pts = np.array(pts)
        fig, axes = plt.subplots(1, 2, figsize=(9, 3.8))
        lines = ["| N | regressor | r | p |", "|---|---|---|---|"]
        for ax, col, label in ((axes[0], 1, "Δ (chaos)"), (axes[1], 2, "D̄ (kilo-ticks)")):
            for n in np.unique(pts[:, 0]):
                sel = pts[pts[:, 0] == n]
                ax.scatter(sel[:, col], sel[:, 3], s=12, label=f"N={int(n)}")
                if len(sel) >= 3 and np.ptp(sel[:, col]) > 0:
                    lr = stats.linregress(sel[:, col], sel[:, 3])
                    xs = np.linspace(sel[:, col].min(), sel[:, col].max(), 10)
                    ax.plot(xs, lr.intercept + lr.slope * xs)
                    lines.append(f"| {int(n)} | {label} | {lr.rvalue:.2f} | {lr.pvalue:.2g} |")
            ax.set_xlabel(label)
            ax.set_ylabel("t_f (s)")
            ax.set_yscale("log")
            ax.legend(fontsize=7)
        fig.suptitle("t_f against chaos and mean straight duration (Fig. 5)")
        name = self._save(fig, "fig5_regressions.png")
        raster = self._raster()
        self.sections.append(f"## Behaviour (Fig. 5, Fig. 6)\n\n![]({name})\n\n" + "\n".join(lines)
                             + (f"\n\n![]({raster})\n" if raster else "\n"))

    def _raster(self):
        from kilobot_controllers.boolean_network import BooleanNetwork
        from kilobot_sim.studies.runner import network_seed

        plt = _plt()
        nets = []
        rbn = _means_by_strategy(self.store.units("rbn"))
        if rbn:
            best = min(rbn, key=lambda s: np.mean(rbn[s]))
            n, m = _parse_strategy(best)
            nets.append((f"best RBN ({best})", BooleanNetwork.random(n, network_seed(self.runner.seed, n, m))))
        for path in sorted((self.runner.results / "evolve").glob("*.jsonl"))[:1]:
            genome = json.loads(path.read_text().splitlines()[-1])["best_genome"]
            nets.append((f"best EBN ({path.stem})", BooleanNetwork.from_genome(np.array(genome))))
        if not nets:
            return None
        fig, axes = plt.subplots(len(nets), 1, figsize=(8, 2.4 * len(nets)), squeeze=False,
                                 constrained_layout=True)
        for ax, (label, net) in zip(axes[:, 0], nets):
            state = np.random.default_rng(0).integers(0, 2, net.n_nodes).astype(np.uint8)
            rows = []
            for _ in range(120):
                rows.append(state.copy())
                state = net.step(state)
            ax.imshow(np.array(rows).T, aspect="auto", cmap="Greys", interpolation="nearest")
            ax.set_ylabel("node")
            ax.set_title(label, fontsize=9)
        axes[-1, 0].set_xlabel("network step (one per decision)")
        fig.suptitle("Node activation over time (Fig. 6)")
        return self._save(fig, "fig6_activation_raster.png")

    # ---- assemble ------------------------------------------------------------------------------
    def write(self) -> Path:
        for part in (self.baseline, self.sweep, self.rbn, self.evolve, self.behaviour):
            part()
        r = self.runner
        head = (f"# Kilobot exploration strategies: results\n\nProfile `{r.profile}`, scale "
                f"`{r.scale_name}`, seed {r.seed}, code {r.version}. Units done: "
                f"{json.dumps(r.store.counts())}. Times are in the paper's unit, kilo-ticks / 32"
                + (f" (simulated seconds x {r.cfg.kilo_ticks_per_s}/32 under this profile)."
                   if r.cfg.kilo_ticks_per_s != 32 else ", which are simulated seconds here.")
                + "\n")
        md = "\n".join([head, *self.sections]) or head
        (self.out / "report.md").write_text(md)
        html = md
        for path in self.figures:
            data = base64.b64encode(path.read_bytes()).decode()
            html = html.replace(f"]({path.name})", f"](data:image/png;base64,{data})")
        (self.out / "report.html").write_text(_markdown_to_html(html))
        return self.out / "report.html"


def _markdown_to_html(md: str) -> str:
    """A small Markdown subset: headings, images, tables, paragraphs."""
    import html as h
    import re

    out, table = [], []

    def flush_table():
        if table:
            rows = [r for r in table if not re.fullmatch(r"\|[-| ]+\|", r)]
            cells = [[c.strip() for c in r.strip("|").split("|")] for r in rows]
            out.append("<table>" + "".join(
                "<tr>" + "".join(f"<{'th' if i == 0 else 'td'}>{h.escape(c)}</{'th' if i == 0 else 'td'}>"
                                 for c in row) + "</tr>" for i, row in enumerate(cells)) + "</table>")
            table.clear()

    for line in md.splitlines():
        if line.startswith("|"):
            table.append(line)
            continue
        flush_table()
        if line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            out.append(f"<h{level}>{h.escape(line[level:].strip())}</h{level}>")
        elif line.startswith("!["):
            src = line[line.index("(") + 1:-1]
            out.append(f'<p><img src="{src}" style="max-width:100%"></p>')
        elif line.strip():
            out.append(f"<p>{h.escape(line)}</p>")
    flush_table()
    return ("<!doctype html><meta charset='utf-8'><title>Kilobot report</title>"
            "<style>body{font-family:sans-serif;max-width:60em;margin:auto}"
            "table{border-collapse:collapse}td,th{border:1px solid #999;padding:2px 6px}</style>"
            + "\n".join(out))


