"""The store as one tidy table: a row per unit (one evaluation of one strategy), parameters as
columns, units in the column names. `kilobot-swarm study export` writes it as CSV or Parquet, and
the report builds every table and figure from it.

Times are in the paper's unit, kilo-ticks / 32 (`_paper_s`), and in simulated seconds (`_s`).
Every fit is recomputed from the unit's stored first passage steps (and kept with the unit), so a
unit reads the same whichever worker ran it: ours (least squares on the Kaplan-Meier CDF), the
censored MLE, and the authors' capped fit (lambda <= 75 000 kilo-ticks).
"""
from __future__ import annotations

import math
from pathlib import Path

STUDIES = ("baseline", "lmcrw-sweep", "rbn", "evolve")


def stored_fits(runner, unit: dict) -> dict:
    """The unit's fits (runner.unit_fits) as stored with it; stored once for units that lack
    them."""
    from kilobot_sim.studies.runner import unit_fits

    result = unit["result"]
    if "fits_paper_s" not in result:
        result = {**result, "fits_paper_s": unit_fits(result, runner.cfg)}
        runner.store.set_result(unit["key"], result)
        unit["result"] = result
    return result["fits_paper_s"]


def _columns(strategy) -> dict:
    """The strategy's parameter columns that apply to it (rho and alpha as floats)."""
    return {k: float(v) if k in ("rho", "alpha") else v
            for k, v in strategy.columns().items() if v is not None}


def _num(v):
    return math.nan if v is None else float(v)


def rows(runner) -> list[dict]:
    to_s = 32.0 / runner.cfg.kilo_ticks_per_s  # paper "s" -> simulated seconds
    behaviour = {u["strategy"]: u["result"] for u in runner.store.units("behaviour")}
    out = []
    for study in STUDIES:
        for u in runner.store.units(study):
            f = stored_fits(runner, u)
            res = u["result"]
            steps = res.get("first_passage_steps") or [[]]
            row = {"study": study, "strategy": u["strategy"], "controller": None, "rho": math.nan,
                   "alpha": math.nan, "nodes": math.nan, "network_index": math.nan,
                   "run": math.nan, **_columns(u["parameters"]),
                   "evaluation": u["evaluation"], "trials": len(steps), "robots": len(steps[0])}
            for name, key in (("t_f", "t_f"), ("lambda", "lambda"), ("capped_t_f", "capped_t_f"),
                              ("capped_lambda", "capped_lambda"), ("mle_t_f", "mle_t_f"),
                              ("mle_lambda", "mle_lambda")):
                value = _num(f.get(key))
                if f.get(key) is None and key.endswith("t_f") and f.get("n_found") == 0:
                    value = math.inf
                row[f"{name}_paper_s"] = value
                row[f"{name}_s"] = value * to_s
            row["k"], row["capped_k"], row["mle_k"] = (_num(f.get("k")), _num(f.get("capped_k")),
                                                       _num(f.get("mle_k")))
            row["fraction_found"] = _num(f.get("fraction_found"))
            row["extrapolated"] = bool(f.get("extrapolated"))
            row["fit_failed"] = not math.isfinite(row["t_f_paper_s"])
            row["horizon_paper_s"] = _num(f.get("horizon"))
            seg = res.get("segments")
            row["decisions"] = sum(s[0] for s in seg) if seg else math.nan
            row["d_bar_unit_kilo_ticks"] = (sum(s[1] for s in seg) / row["decisions"]
                                            if seg and row["decisions"] else math.nan)
            b = behaviour.get(u["parameters"].behaviour_key)
            row["delta"] = _num(b["delta"]) if b else math.nan
            row["d_bar_kilo_ticks"] = _num(b.get("mean_straight_kilo_ticks")) if b else math.nan
            row.update({"scale": runner.scale_name, "profile": runner.profile,
                        "seed": u["seed"], "key": u["key"]})
            out.append(row)
    return out


def frame(runner):
    import pandas as pd

    return pd.DataFrame(rows(runner))


def export(runner, fmt: str = "csv", path: Path | None = None) -> Path:
    from kilobot_sim.runs import check_creatable

    if fmt not in ("csv", "parquet"):
        raise ValueError(f"expected format csv or parquet, got {fmt!r}")
    path = Path(path) if path else runner.results / f"units.{fmt}"
    check_creatable("out", path, folder=False)  # before the table is made
    df = frame(runner)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        if fmt == "csv":
            df.to_csv(tmp, index=False)
        else:
            df.to_parquet(tmp, index=False)
        tmp.replace(path)
    except OSError as exc:
        from kilobot_sim.runs import named

        raise named(exc, path) from None
    finally:
        tmp.unlink(missing_ok=True)  # a full disk or a failed write leaves nothing behind
    return path
