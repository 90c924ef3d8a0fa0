"""Studies at a tiny scale: their files and shapes, resume after a forced kill, the report, bad
input, and the headline study through ROS workers."""
import dataclasses
import json
import re
import os
import signal
import sqlite3
import subprocess
import sys
import time

import numpy as np
import pytest

from kilobot_sim.commands.main import main
from kilobot_sim.studies.export import frame
from kilobot_sim.studies.runner import Local, StudyRunner, make_scale

WORLD = {"trial_length_s": 120.0}


def runner(path, **scale):
    return StudyRunner(path, make_scale("tiny", scale), "tiny", "argos", 1, Local(), progress=False,
                       overrides=WORLD)


@pytest.mark.slow  # every study and every figure, end to end (20 s on 2 idle cores)
def test_every_study_stores_units_of_the_right_shape_and_the_report_has_every_figure(tmp_path):
    r = runner(tmp_path, networks=3)
    r.lmcrw_sweep()
    r.rbn()
    r.evolve()
    r.behaviour()
    s = make_scale("tiny", {"networks": 3})
    assert r.status()["lmcrw-sweep"] == {"done": len(s.rho) * len(s.alpha) * s.evaluations,
                                         "of": len(s.rho) * len(s.alpha) * s.evaluations}
    assert r.status()["rbn"]["done"] == len(s.sizes) * s.networks * s.evaluations
    assert r.status()["evolve"]["done"] == s.ga_runs * s.evaluations
    for unit in r.store.units("rbn"):
        assert len(unit["result"]["first_passage_steps"]) == s.trials
        assert len(unit["result"]["first_passage_steps"][0]) == 20
    # D-bar of a network is the mean straight duration its robots decided in its exploration
    # trials: the same as the engine's tallies over those trials
    from kilobot_controllers.specs import rbn_spec
    from kilobot_sim.engine import simulate
    from kilobot_sim.studies.runner import network_seed

    beh = {u["strategy"]: u["result"] for u in r.store.units("behaviour")}
    recs = [simulate(r.cfg, rbn_spec(20, network_seed(1, 20, 1)), 1, s.trials, e)
            for e in range(s.evaluations)]
    decisions = sum(int(x.segments[:, 0].sum()) for x in recs)
    decided = sum(int(x.segments[:, 1].sum()) for x in recs)
    assert beh["rbn/N=20/m=1"]["decisions"] == decisions > 0
    assert beh["rbn/N=20/m=1"]["mean_straight_kilo_ticks"] == pytest.approx(decided / decisions)
    from kilobot_sim.studies.report import Report

    html = Report(r).write()
    md = (tmp_path / "report" / "report.md").read_text()
    figures = ("fig2_lmcrw_heatmap", "fig3_rbn_boxplots", "fig4_rbn_vs_ebn", "evolution_fitness",
               "fig5_regressions", "fig6_activation_raster", "survival")
    for fig in figures:
        assert f"]({fig}.png)" in md
        assert (tmp_path / "report" / f"{fig}.svg").read_text().lstrip().startswith("<?xml")
    text = html.read_text()
    assert text.count("data:image/png;base64,") == md.count("](") - md.count("](#") == len(figures)
    # a table of contents whose every link has its heading; the header is sentences, no JSON
    import re

    links = re.findall(r"\]\(#([^)]+)\)", md)
    assert len(links) == md.count("\n## ") >= 5
    assert all(f'<h2 id="{a}">' in text for a in links)
    assert md.splitlines()[2].startswith("This report covers ") and "{" not in md.splitlines()[2]
    # cells never wrap (tables scroll instead); a click on a figure shows it full size
    assert "white-space:nowrap" in text and "classList.toggle('full')" in text
    assert "kilo-tick" not in md and "Kilobot ticks (32 per s)" in md
    # rendered by a Markdown library: tables and code spans become HTML, no Markdown is left
    assert "<table>" in text and "<code>" in text and "`" not in text.split("</style>")[1]
    # content a reader needs, not only files: the paper's numbers beside ours, a caption per
    # figure naming its n, scale and the paper's counterpart, the banner, the flagged strategies
    assert "988" in md
    assert "65 / 33 / 2" in md  # Table I, N = 20, the paper's
    assert "0 / 16.7 / 83.3" in md  # Table II, N = 20, the paper's
    captions = [line for line in md.splitlines() if line.startswith("*Figure:")]
    assert len(captions) == len(figures)
    assert all("scale `tiny`" in c and "Paper:" in c for c in captions)
    assert "**Below paper scale.**" in md and "S (trials per evaluation) 2 (paper 100)" in md
    assert "statistical power" in md
    flagged = md.split("## Flagged strategies")[1]
    d = frame(r)
    bad = d[d.fit_failed | d.extrapolated].strategy.unique()
    assert len(bad) and all(f"| {s} |" in flagged for s in bad)
    assert "p < (Bonferroni)" in md and f"| 20 | 3 | {0.05 / 3:.2g} |" in md
    csv = (tmp_path / "report" / "lmcrw_sweep.csv").read_text().splitlines()
    assert len(csv) == 1 + len(s.rho) * len(s.alpha)


def test_rerun_skips_done_units(tmp_path):
    r = runner(tmp_path)
    r.lmcrw_sweep()
    stamp = {u["key"]: u["result"]["engine_s"] for u in r.store.units("lmcrw-sweep")}
    r.lmcrw_sweep()
    assert {u["key"]: u["result"]["engine_s"] for u in r.store.units("lmcrw-sweep")} == stamp


@pytest.mark.slow  # a study process killed and resumed (20 s on 2 idle cores)
def test_resume_after_a_forced_kill_gives_identical_results(tmp_path):
    args = ["study", "rbn", "--scale", "tiny", "--set", "networks=4", "--world",
            "trial_length_s=600", "--no-progress"]
    whole, broken = tmp_path / "whole", tmp_path / "broken"
    assert main([*args, "--results", str(whole)]) == 0
    proc = subprocess.Popen([sys.executable, "-m", "kilobot_sim.commands", *args, "--results",
                             str(broken)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    db = broken / "results.sqlite"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if db.exists():
            try:
                n = sqlite3.connect(db).execute("SELECT COUNT(*) FROM units WHERE study='rbn'").fetchone()[0]
            except sqlite3.Error:
                n = 0
            if n >= 2:
                break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait(30)
    assert main([*args, "--results", str(broken)]) == 0

    def units(path):
        con = sqlite3.connect(path / "results.sqlite")
        return dict(con.execute("SELECT key, t_f FROM units ORDER BY key").fetchall())

    assert units(broken) == units(whole)


def exit_code(argv: list[str]) -> int:
    """main's return code, or argparse's exit code for a usage error (a kind of study that
    does not exist, an option the kind does not take)."""
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


@pytest.mark.parametrize("args, key", [
    (["study", "sweeps"], "study"),
    (["study", "lmcrw-sweep", "--set", "rho=[0.5, 1.5]"], "rho"),
    (["study", "rbn", "--set", "sizes=[21]"], "sizes"),
    (["study", "rbn", "--scale", "huge"], "scale"),
    (["study", "rbn", "--set", "networks=0"], "networks"),
])
def test_bad_study_input(tmp_path, capsys, args, key):
    assert exit_code([*args, "--results", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and key in err
    assert not (tmp_path / "r").exists()


def test_results_of_another_config_are_refused_and_kept(tmp_path, capsys):
    base = ["study", "lmcrw-sweep", "--scale", "tiny", "--world", "trial_length_s=60",
            "--no-progress", "--results", str(tmp_path)]
    assert main(base) == 0

    def units():
        con = sqlite3.connect(tmp_path / "results.sqlite")
        return con.execute("SELECT key, t_f, result FROM units ORDER BY key").fetchall()

    before = units()
    assert main([*base, "--seed", "2"]) == 2
    assert "differs in seed" in capsys.readouterr().err
    # another world config names its key (before: "it differs in overrides, config")
    assert main([*base[:-3], "--world", "trial_length_s=30", *base[-3:]]) == 2
    err = capsys.readouterr().err
    assert "differs in trial_length_s (the folder's 60.0, this run's 30.0)" in err, err
    assert main(["study", "status", "--scale", "tiny", "--world", "trial_length_s=60",
                 "--results", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "lmcrw-sweep: 6 of 6 units done, 0 left" in out
    assert "CPU-hours" in out and "measured over 6 units of this store" in out  # which rate
    assert units() == before and len(before) == 6


def test_a_tiny_folder_never_feeds_a_quick_run(tmp_path, capsys):
    """Scales never mix: a quick run in a tiny run's folder is refused in one line and reuses
    nothing, and so is a changed S under the same scale name; a unit's key names its S and a
    digest of everything that makes its numbers."""
    world = ["--world", "trial_length_s=60", "--no-progress", "--results", str(tmp_path)]
    assert main(["study", "lmcrw-sweep", "--scale", "tiny", *world]) == 0
    con = sqlite3.connect(tmp_path / "results.sqlite")
    before = con.execute("SELECT key, result FROM units ORDER BY key").fetchall()
    assert all("/S=2/id=" in k for k, _ in before)
    capsys.readouterr()
    assert main(["study", "lmcrw-sweep", "--scale", "quick", *world]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "differs in scale" in err
    assert main(["study", "lmcrw-sweep", "--scale", "tiny", "--set", "trials=3", *world]) == 2
    assert "scale keys trials" in capsys.readouterr().err
    assert con.execute("SELECT key, result FROM units ORDER BY key").fetchall() == before
    # the same request with another S is another unit, never the stored one
    from kilobot_sim.studies.runner import unit_identity

    r = runner(tmp_path / "other")
    job = r.job({"name": "lmcrw", "rho": 0.75, "alpha": 1.8}, 0, 2)
    world_cfg = r.cfg.to_dict()
    assert unit_identity(job, world_cfg) != unit_identity(r.job(job.controller, 0, 3), world_cfg)
    assert unit_identity(job, world_cfg) != unit_identity(dataclasses.replace(job, seed=2),
                                                          world_cfg)
    assert unit_identity(job, world_cfg) != unit_identity(
        job, {**world_cfg, "trial_length_s": 61.0})


def test_results_default_to_a_folder_per_scale(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["study", "lmcrw-sweep", "--scale", "tiny", "--set", "rho=[0.75]", "--world",
                 "trial_length_s=30", "--no-progress"]) == 0
    assert (tmp_path / "runs" / "study-tiny" / "results.sqlite").is_file()
    assert not (tmp_path / "runs" / "study").exists()


def test_status_of_a_missing_folder_is_refused_and_report_of_an_empty_store_fails(tmp_path, capsys):
    missing = tmp_path / "nothing"
    assert main(["study", "status", "--scale", "tiny", "--results", str(missing)]) == 2
    err = capsys.readouterr().err
    assert "results.sqlite" in err and str(missing) in err and not missing.exists()
    runner(tmp_path / "empty")  # a store with its settings and no unit
    for cmd in ("report", "export"):
        assert main(["study", cmd, "--scale", "tiny", "--world", "trial_length_s=120",
                     "--results", str(tmp_path / "empty")]) == 1
        assert "no units in" in capsys.readouterr().err
    assert not (tmp_path / "empty" / "report").exists()


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_export_is_one_tidy_row_per_unit(tmp_path, capsys, fmt):
    import pandas as pd

    r = runner(tmp_path, rho=[0.75])
    r.lmcrw_sweep()
    r.rbn()
    assert main(["study", "export", "--scale", "tiny", "--set", "rho=[0.75]", "--world",
                 "trial_length_s=120", "--format", fmt, "--results", str(tmp_path)]) == 0
    path = tmp_path / f"units.{fmt}"
    assert f"export: {path}" in capsys.readouterr().out
    df = pd.read_csv(path) if fmt == "csv" else pd.read_parquet(path)
    units = {u["key"]: u for s in ("lmcrw-sweep", "baseline", "rbn") for u in r.store.units(s)}
    assert len(df) == len(units) and set(df.key) == set(units)
    for col in ("rho", "alpha", "nodes", "network_index", "evaluation", "trials", "t_f_paper_s",
                "t_f_s", "lambda_paper_s", "k", "capped_t_f_paper_s", "capped_k", "mle_t_f_s",
                "fraction_found", "extrapolated", "fit_failed", "delta", "d_bar_kilo_ticks"):
        assert col in df.columns
    rbn = df[df.study == "rbn"]
    # a unit whose fit is measured, if there is one (an extrapolated Weibull is ill-conditioned:
    # its t_f moves by a fraction of a percent with the unit it is fitted in)
    row = (rbn[~rbn.extrapolated.astype(bool)] if (~rbn.extrapolated.astype(bool)).any()
           else rbn).iloc[0]
    unit = units[row.key]
    steps = np.array(unit["result"]["first_passage_steps"])
    assert row.trials == steps.shape[0] == 2 and row.nodes == 20
    assert row.fraction_found == pytest.approx((steps >= 0).mean())
    # t_f in both units: the paper's (kilo-ticks / 32) is simulated seconds x 31/32 under argos
    if np.isfinite(row.t_f_s):
        assert row.t_f_paper_s == pytest.approx(row.t_f_s * 31 / 32)
        assert row.t_f_s == pytest.approx(unit["t_f"], rel=1e-3 if not row.extrapolated else 0.01)


@pytest.mark.ros
def test_headline_study_through_ros_workers_exports_what_a_local_run_exports(tmp_path, capsys):
    """Before, a worker's `done` reply carried no segment tallies: the behaviour study re-ran
    only each network's first unit, so D-bar, "decisions" and the export differed from a local
    run of the same study."""
    common = ["study", "headline", "--scale", "tiny", "--world", "trial_length_s=120",
              "--no-progress"]
    assert main([*common, "--workers", "2", "--results", str(tmp_path / "ros")]) == 0
    out = capsys.readouterr().out
    assert out.strip().splitlines()[-1].startswith("report: ")
    counts = StudyRunner(tmp_path / "ros", make_scale("tiny", {}), "tiny", "argos", 1, Local(),
                         progress=False, overrides={"trial_length_s": 120.0}).store.counts()
    assert counts["baseline"] == 3 and counts["rbn"] == 6 and counts["evolve"] == 3
    # the same study on the batch engine in this process
    assert main([*common, "--results", str(tmp_path / "local")]) == 0
    for where in ("ros", "local"):
        assert main(["study", "export", "--scale", "tiny", "--world", "trial_length_s=120",
                     "--results", str(tmp_path / where)]) == 0
    ros = (tmp_path / "ros" / "units.csv").read_bytes()
    assert ros == (tmp_path / "local" / "units.csv").read_bytes()
    # every stored field but the timings, as a local unit stores it (no reply envelope)
    timing = {"engine_s", "engine_cpu_s", "threads"}
    stored = {}
    for where in ("ros", "local"):
        con = sqlite3.connect(tmp_path / where / "results.sqlite")
        stored[where] = {k: {f: v for f, v in json.loads(r).items() if f not in timing}
                         for k, r in con.execute("SELECT key, result FROM units")}
        con.close()
    assert stored["ros"] == stored["local"]
    assert all(r.get("segments") for k, r in stored["ros"].items() if "behaviour" not in k)


def test_a_rejected_study_command_writes_nothing_and_the_corrected_one_runs(tmp_path, capsys):
    results = tmp_path / "r"
    base = ["study", "lmcrw-sweep", "--scale", "tiny", "--world", "trial_length_s=60",
            "--no-progress", "--results", str(results)]
    assert main([*base, "--seed", "-1"]) == 2
    assert "seed" in capsys.readouterr().err and not results.exists()
    assert main([*base, "--seed", "1"]) == 0


@pytest.mark.ros
def test_two_studies_on_one_ros_domain_store_their_own_units(tmp_path):
    """Both export the same ROS_DOMAIN_ID: before, their workers had the same names and 16 and
    20 of 45 stored units were the other study's."""
    from tests.ros_graph import fresh_domain, ros_env

    env = ros_env(fresh_domain())
    args = ["study", "rbn", "--scale", "tiny", "--workers", "1", "--world", "trial_length_s=120",
            "--no-progress"]
    procs = {seed: subprocess.Popen([sys.executable, "-m", "kilobot_sim.commands", *args, "--seed",
                                     str(seed), "--results", str(tmp_path / f"s{seed}")],
                                    env=env, stdout=subprocess.DEVNULL,
                                    stderr=open(tmp_path / f"s{seed}.err", "w"))
             for seed in (1, 2)}
    try:
        for seed, p in procs.items():
            assert p.wait(600) == 0, (tmp_path / f"s{seed}.err").read_text()[-2000:]
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait(10)
    for seed in (1, 2):
        local = StudyRunner(tmp_path / f"local{seed}", make_scale("tiny", {}), "tiny", "argos",
                            seed, Local(), progress=False, overrides=WORLD)
        local.rbn()
        con = sqlite3.connect(tmp_path / f"s{seed}" / "results.sqlite")
        ros = dict(con.execute("SELECT key, result FROM units").fetchall())
        want = {u["key"]: u["result"]["first_passage_steps"]
                for study in ("baseline", "rbn") for u in local.store.units(study)}
        assert {k: json.loads(v)["first_passage_steps"] for k, v in ros.items()} == want


@pytest.mark.ros
def test_a_study_whose_worker_is_killed_goes_on_with_the_other(tmp_path):
    from tests.ros_graph import fresh_domain, ros_env

    from kilobot_sim import nodes as N

    args = ["study", "rbn", "--scale", "tiny", "--set", "networks=3", "--workers", "2",
            "--world", "trial_length_s=600", "--no-progress", "--results", str(tmp_path / "ros")]
    study = subprocess.Popen([sys.executable, "-m", "kilobot_sim.commands", *args],
                             env=ros_env(fresh_domain()), stdout=subprocess.DEVNULL,
                             stderr=open(tmp_path / "study.err", "w"))
    db = tmp_path / "ros" / "results.sqlite"
    try:
        deadline = time.monotonic() + 300
        while True:  # polling the store and the process table, not DDS
            assert time.monotonic() < deadline and study.poll() is None
            try:
                n = sqlite3.connect(db).execute("SELECT COUNT(*) FROM units").fetchone()[0]
            except sqlite3.Error:
                n = 0
            if n >= 2:
                break
            time.sleep(0.1)
        workers = [int(e) for e in os.listdir("/proc") if e.isdigit()
                   and _parent(int(e)) == study.pid
                   and N.WORKER in open(f"/proc/{e}/cmdline").read()]
        assert len(workers) == 2
        os.kill(workers[0], signal.SIGKILL)
        killed = time.monotonic()
        assert study.wait(300) == 0, (tmp_path / "study.err").read_text()[-2000:]
        after_kill = time.monotonic() - killed
    finally:
        if study.poll() is None:
            study.kill()
            study.wait(10)
    assert after_kill < 120  # the pool's reply timeout: the dead worker's unit went elsewhere
    local = StudyRunner(tmp_path / "local", make_scale("tiny", {"networks": 3}), "tiny", "argos", 1,
                        Local(), progress=False, overrides={"trial_length_s": 600.0})
    local.rbn()
    ros = dict(sqlite3.connect(db).execute("SELECT key, t_f FROM units").fetchall())
    assert ros == {u["key"]: u["t_f"] for s in ("baseline", "rbn") for u in local.store.units(s)}


def _parent(pid: int) -> int:
    try:
        return int(open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return -1


def test_reproduction_command_writes_report_and_tidy_csv(tmp_path, capsys):
    """`study reproduction` (docs/reproduction at the `reference` scale) checked at tiny scale."""
    assert main(["study", "reproduction", "--scale", "tiny", "--set", "rho=[0.75]", "--world",
                 "trial_length_s=60", "--no-progress", "--results", str(tmp_path)]) == 0
    report = tmp_path / "report"
    assert f"report: {report / 'report.html'}" in capsys.readouterr().out
    import pandas as pd

    df = pd.read_csv(report / "units.csv")
    assert set(df.study) == {"lmcrw-sweep", "baseline", "rbn"}
    md = (report / "report.md").read_text()
    assert "## LMCRW sweep (Fig. 2)" in md and "Table I" in md and "Fig. 5" in md


def test_compat_original_code_reaches_the_studies_and_the_ga(tmp_path):
    """--world compat=original-code: the GA and its post-evaluation decode genomes as the authors'
    code did (Hankel) and every fit uses their Kaplan-Meier (one robot short at risk)."""
    import numpy as np

    from kilobot_controllers.specs import spec_from_dict
    from kilobot_sim.engine import simulate
    from kilobot_sim.survival import fit_records

    world = {"trial_length_s": 300.0, "compat": "original-code"}
    r = StudyRunner(tmp_path, make_scale("tiny", {}), "tiny", "argos", 1, Local(), progress=False,
                    overrides=world)
    r.evolve()
    genome = json.loads((tmp_path / "evolve" / "N20_run0.jsonl").read_text()
                        .splitlines()[-1])["best_genome"]
    unit = r.store.units("evolve")[0]
    steps = np.array(unit["result"]["first_passage_steps"])
    job = r.job({"name": "bn", "genome": genome}, unit["evaluation"], r.scale.post_trials)

    def run(decoding):
        spec = spec_from_dict({"name": "bn", "genome": genome, "decoding": decoding})
        return simulate(r.cfg, spec, job.seed, job.trial_indices, job.evaluation)

    hankel, row_major = run("hankel"), run("row-major")
    assert np.array_equal(steps, hankel.first_passage_steps)
    assert not np.array_equal(hankel.final_poses, row_major.final_poses)
    one_short = fit_records(hankel, mle=False, at_risk_one_short=True)
    assert unit["result"]["fit"]["t_f"] == pytest.approx(one_short.t_f_)
    assert fit_records(hankel, mle=False).km_cdf_[-1] != pytest.approx(one_short.km_cdf_[-1])


def _units_of(path):
    con = sqlite3.connect(path / "results.sqlite")
    rows = con.execute("SELECT key, study, strategy, result FROM units ORDER BY key").fetchall()
    con.close()
    return {k: (study, strategy, json.loads(r)["first_passage_steps"]) for k, study, strategy, r
            in rows}


@pytest.mark.parametrize("studies", [
    ("rbn",),
    pytest.param(("lmcrw-sweep", "rbn", "evolve"), marks=pytest.mark.slow, id="every-study")])
def test_shards_merged_equal_a_whole_run(tmp_path, capsys, studies):
    """--shard i/n runs a deterministic part of the strategies (every unit in exactly one
    shard, a strategy's units together), each into its own folder; merging them gives the
    whole run's units and GA checkpoints, and the merged folder reports. The fast case shards
    the rbn study alone (the baseline and 3 networks over 3 shards) and makes no report; the
    slow one every study with the GA, and the report (each unit's MLE fit is most of the
    cost, twice over: whole and sharded)."""
    common = ["--scale", "tiny", "--world", "trial_length_s=60", "--no-progress", "--set",
              "networks=3"]
    whole, merged = tmp_path / "whole", tmp_path / "merged"
    shards = [tmp_path / f"s{i}" for i in range(3)]
    for study in studies:
        assert main(["study", study, *common, "--results", str(whole)]) == 0
        for i, path in enumerate(shards):
            assert main(["study", study, *common, "--shard", f"{i}/3", "--results",
                         str(path)]) == 0
    parts = [_units_of(p) for p in shards]
    assert sum(len(p) for p in parts) == len(_units_of(whole))
    assert all(parts)  # each shard got work
    strategies = [{v[1] for v in p.values()} for p in parts]
    assert not (strategies[0] & strategies[1]) and not (strategies[1] & strategies[2])
    # a shard's folder takes only its own shard, and a whole run never goes into it
    assert main(["study", "rbn", *common, "--shard", "1/3", "--results", str(shards[0])]) == 2
    assert main(["study", "rbn", *common, "--results", str(shards[0])]) == 2
    assert "shard" in capsys.readouterr().err
    assert main(["study", "merge", *map(str, shards), "--into", str(merged)]) == 0
    assert _units_of(merged) == _units_of(whole)
    checkpoints = list((whole / "evolve").glob("*.jsonl"))
    assert len(checkpoints) == ("evolve" in studies)  # tiny: one GA run
    for ck in checkpoints:
        assert (merged / "evolve" / ck.name).read_text() == ck.read_text()
    if "evolve" in studies:
        assert main(["study", "report", *common, "--results", str(merged)]) == 0
    # merging again adds nothing; stores of other settings are refused, naming the key
    assert main(["study", "merge", str(shards[0]), "--into", str(merged)]) == 0
    other = tmp_path / "other"  # a store with its settings and no unit yet
    StudyRunner(other, make_scale("tiny", {}), "tiny", "argos", 1, Local(), progress=False,
                overrides={"trial_length_s": 30.0})
    capsys.readouterr()
    assert main(["study", "merge", str(shards[0]), str(other), "--into",
                 str(tmp_path / "m2")]) == 2
    err = capsys.readouterr().err
    assert "differs in trial_length_s" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "m2").exists()


@pytest.mark.parametrize("args, key", [
    ("study rbn --shard 3/3", "shard"), ("study rbn --shard x", "shard"),
    ("study rbn --shard 0/0", "shard"), ("study status --shard 0/2", "shard"),
    ("study merge", "merge"), ("study merge nowhere --into x", "merge"),
    ("study rbn extra", "extra"), ("study rbn --into x", "into")])
def test_bad_shard_and_merge_input(tmp_path, capsys, args, key, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert exit_code(args.split()) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0]
    assert not any(tmp_path.iterdir())


def test_status_projects_wall_time_for_1_4_and_16_machines(tmp_path, capsys):
    r = runner(tmp_path)
    r.lmcrw_sweep()
    est = r.estimate()
    walls = est["wall_hours_per_machines"]
    assert walls[1] == pytest.approx(est["wall_hours"])
    # sharding divides the work, never below the longest GA run (which cannot be split)
    assert walls[4] == pytest.approx(max(walls[1] / 4, est["longest_ga_run_hours"]))
    assert walls[16] == pytest.approx(max(walls[1] / 16, est["longest_ga_run_hours"]))
    assert 0 < est["longest_ga_run_hours"] < walls[1]
    assert main(["study", "status", "--scale", "tiny", "--world", "trial_length_s=120",
                 "--results", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "1 machine" in out and "4 machines" in out and "16 machines" in out


def test_the_first_compile_is_announced_once_and_never_when_cached(monkeypatch, capsys, tmp_path):
    """The line comes when numba's cache index holds no batch kernel, once per process."""
    import kilobot_sim
    from kilobot_controllers.specs import LMCRWSpec
    from kilobot_sim import engine
    from kilobot_sim.config import load_profile

    cfg = load_profile("paper", trial_length_s=1.0)
    engine.simulate(cfg, LMCRWSpec(0.75, 1.8), 1, 1)
    assert engine.kernels_cached()
    capsys.readouterr()
    monkeypatch.setattr(engine, "_kernels_checked", False)
    engine.simulate(cfg, LMCRWSpec(0.75, 1.8), 1, 1)
    assert "compiling" not in capsys.readouterr().err
    monkeypatch.setattr(engine, "_kernels_checked", False)
    # as on a fresh install: numba's own index file for this checkout's kernel is not there
    monkeypatch.setattr(kilobot_sim, "KERNEL_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(engine, "_batch_kernel_index", lambda: str(tmp_path / "run_pairs.nbi"))
    engine.simulate(cfg, LMCRWSpec(0.75, 1.8), 1, 1)
    engine.simulate(cfg, LMCRWSpec(0.5, 1.8), 1, 1)
    err = capsys.readouterr().err
    assert err.count("compiling the simulation kernels, first run only, about 20-70 s") == 1


@pytest.mark.slow
def test_the_first_compile_is_announced_in_a_fresh_process(tmp_path):
    """A fresh kernel cache: one line before the compile; a second process finds the kernels
    cached and prints nothing."""
    code = ("from kilobot_sim.config import load_profile\n"
            "from kilobot_sim.engine import simulate\n"
            "from kilobot_controllers.specs import LMCRWSpec\n"
            "cfg = load_profile('paper', trial_length_s=1.0)\n"
            "simulate(cfg, LMCRWSpec(0.75, 1.8), 1, 2); simulate(cfg, LMCRWSpec(0.5, 1.8), 1, 2)\n")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    first = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                           check=True, timeout=600)
    assert first.stderr.count("compiling the simulation kernels, first run only") == 1
    second = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                            text=True, check=True, timeout=600)
    assert "compiling" not in second.stderr


@pytest.mark.ros
def test_workers_discover_uses_every_worker_on_the_domain(tmp_path):
    """`--workers discover` starts no worker: it uses the two already on the ROS domain (of any
    name) and stores the units a local run stores."""
    from kilobot_sim import nodes as N
    from tests.ros_graph import node_processes, ros_env

    with node_processes(tmp_path) as group:
        for name in ("host_a_worker", "host_b_worker"):
            group.start(name, N.SIMULATOR, "--ros-args", "-p", "lockstep:=false", "-r",
                        f"__node:={name}")
        study = subprocess.run(
            [sys.executable, "-m", "kilobot_sim.commands", "study", "lmcrw-sweep", "--scale", "tiny",
             "--workers", "discover", "--world", "trial_length_s=120", "--no-progress",
             "--results", str(tmp_path / "ros")], env=ros_env(group.domain),
            capture_output=True, text=True, timeout=600)
        assert study.returncode == 0, study.stderr[-2000:]
        assert "discovered on ROS domain" in study.stderr
        assert all(p.poll() is None for p in group.procs)  # the study left its workers running
    local = runner(tmp_path / "local")
    local.lmcrw_sweep()
    assert _units_of(tmp_path / "ros") == _units_of(tmp_path / "local")


def test_time_left_is_measured_past_the_first_batch_of_a_batched_backend():
    # the local backend stores four units per kernel call within milliseconds of one another:
    # 2 s of engine per batch, i.e. 0.5 s per unit, 100 units. The old estimate timed units 2 and
    # 3 of the first batch (a millisecond apart) and promised about 0.1 s for the rest.
    from kilobot_sim.studies.runner import TimeLeft

    clock = [0.0]
    eta = TimeLeft(100, clock=lambda: clock[0], settle_s=10.0)
    told = []
    for batch in range(25):
        clock[0] = 2.0 * (batch + 1)
        for _ in range(4):
            clock[0] += 0.001
            left = eta.stored()
            if left is not None:
                told.append((eta.done, left))
    assert len(told) == 1  # said once
    done, left = told[0]
    assert done == 25  # the first store at least 10 s after the first batch ended
    assert left == pytest.approx(0.5 * (100 - done), rel=0.05)

    # a backend that hands on one unit at a time (ROS workers): every unit is its own batch
    clock[0] = 0.0
    eta = TimeLeft(100, clock=lambda: clock[0], settle_s=10.0)
    told = []
    for unit in range(100):
        clock[0] += 3.0
        left = eta.stored()
        if left is not None:
            told.append((eta.done, left))
    assert len(told) == 1
    done, left = told[0]
    assert left == pytest.approx(3.0 * (100 - done), rel=1e-9)


def test_the_shipped_reproduction_is_the_reference_scale_run():
    """docs/reproduction/report is what `study reproduction` makes at the `reference` scale: a
    scale change that is not re-run leaves it stale, and this fails."""
    import pandas as pd
    from pathlib import Path

    report = Path(__file__).resolve().parent.parent / "docs" / "reproduction" / "report"
    df = pd.read_csv(report / "units.csv")
    s = make_scale("reference", {})
    assert set(df.profile) == {"argos"} and set(df.seed) == {1} and set(df.trials) == {s.trials}
    counts = df.groupby("study").size().to_dict()
    assert counts == {"lmcrw-sweep": len(s.rho) * len(s.alpha) * s.evaluations,
                      "baseline": s.evaluations,
                      "rbn": len(s.sizes) * s.networks * s.evaluations}
    rbn = df[df.study == "rbn"]
    assert sorted(rbn.nodes.astype(int).unique()) == list(s.sizes)
    assert rbn.groupby("nodes").network_index.nunique().eq(s.networks).all()
    assert rbn.delta.notna().all()  # every network's chaos run is in
    md = (report / "report.md").read_text()
    assert "scale `reference`" in md
    for n in s.sizes:
        assert f"\n| {n} | {s.networks} | " in md  # a Table I row per N


@pytest.mark.slow  # studies and a whole report where nothing is found (15 s on 2 idle cores)
def test_the_report_is_made_when_no_strategy_has_a_finite_t_f(tmp_path, capsys):
    """3 s trials: no robot finds the target. Before, Fig. 5's log axis raised after every unit
    was stored, and the report could never be made."""
    args = ["--scale", "tiny", "--world", "trial_length_s=3", "--no-progress", "--results",
            str(tmp_path)]
    assert main(["study", "headline", *args]) == 0
    assert "report:" in capsys.readouterr().out
    assert (tmp_path / "report" / "fig5_regressions.png").is_file()
    assert all(not np.isfinite(t) for t in frame(runner_of(tmp_path)).t_f_paper_s)
    assert main(["study", "report", *args]) == 0


def runner_of(path):
    return StudyRunner(path, make_scale("tiny", {}), "tiny", "argos", 1, Local(), progress=False,
                       overrides={"trial_length_s": 3.0})


def _damage(path, how):
    con = sqlite3.connect(path)
    con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    con.close()
    data = path.read_bytes()
    if how == "truncated":
        path.write_bytes(data[: len(data) // 2])
    else:  # 4 KB of garbage in the middle of the file
        at = len(data) // 2
        path.write_bytes(data[:at] + bytes(range(256)) * 16 + data[at + 4096:])


DAMAGE_ARGS = ["--scale", "tiny", "--set", "networks=3", "--world", "trial_length_s=120",
               "--no-progress"]


@pytest.fixture(scope="module")
def whole_rbn_store(tmp_path_factory):
    """One whole rbn run and its export, shared by the damaged-store tests: each damages a copy
    of it (the run is deterministic, so a copy is what a second run would store)."""
    whole = tmp_path_factory.mktemp("whole")
    assert main(["study", "rbn", *DAMAGE_ARGS, "--results", str(whole)]) == 0
    assert main(["study", "export", *DAMAGE_ARGS, "--results", str(whole)]) == 0
    return whole


@pytest.mark.parametrize("how", ["truncated", "garbage at an offset"])
@pytest.mark.parametrize("repair", [False, True])
def test_a_damaged_store_keeps_its_intact_units_and_the_rerun_equals_a_whole_run(
        tmp_path, capsys, how, repair, whole_rbn_store):
    """Before, a damaged results.sqlite was refused and every unit had to be computed again."""
    import shutil

    args = DAMAGE_ARGS
    damaged = tmp_path / "damaged"
    shutil.copytree(whole_rbn_store, damaged, ignore=shutil.ignore_patterns("units.csv"))
    _damage(damaged / "results.sqlite", how)
    capsys.readouterr()
    if repair:
        assert main(["study", "repair", "--results", str(damaged)]) == 0
        line = capsys.readouterr().out
    else:
        assert main(["study", "rbn", *args, "--results", str(damaged)]) == 0
        line = capsys.readouterr().err
    kept = int(line.split("kept its ")[1].split()[0])
    assert 0 < kept < 12 and (damaged / "results.sqlite.damaged").is_file()
    if repair:
        assert main(["study", "rbn", *args, "--results", str(damaged)]) == 0
    assert main(["study", "export", *args, "--results", str(damaged)]) == 0
    assert (damaged / "units.csv").read_bytes() == (whole_rbn_store / "units.csv").read_bytes()
    assert main(["study", "repair", "--results", str(damaged)]) == 0
    assert "is whole" in capsys.readouterr().out


def test_the_main_job_ends_with_its_findings_and_one_line_per_step_off_a_terminal(tmp_path, capsys):
    """Before, a study ended with `units: {"baseline": 5, ...}` and said nothing of what it found;
    off a terminal its bars were silent for minutes."""
    assert main(["study", "headline", "--scale", "tiny", "--world", "trial_length_s=120",
                 "--results", str(tmp_path)]) == 0
    captured = capsys.readouterr()
    out = captured.out.strip().splitlines()
    head = out.index(next(ln for ln in out if ln.startswith("headline at scale tiny, profile argos")))
    findings = out[head + 1:]
    assert 3 <= len(findings) <= 5, findings
    assert findings[0].startswith("baseline lmcrw(0.75,1.8): t_f = ") and "the paper: 988 s" in findings[0]
    assert re.search(r"t_f = [0-9]+ \[[0-9]+, [0-9]+\] s", findings[0]) or "no interval" in findings[0]
    assert findings[1].startswith("Table I") and "N = 20: " in findings[1] and "(the paper: 65 / 33 / 2)" in findings[1]
    assert re.search(r"N = 20: [0-9]+ \[[0-9]+, [0-9]+\] / ", findings[1])
    assert findings[2].startswith("best EBN ebn(N=20,run=0): post-evaluated t_f = ")
    assert re.search(r"(better than|similar to|worse than) the baseline|not compared", findings[2])
    assert findings[-1] == f"report: {tmp_path / 'report' / 'report.html'} (and report.md beside it)"
    steps = [ln for ln in captured.err.splitlines() if ln.startswith("headline: step ")]
    assert [s.split(" done")[0] for s in steps] == [
        "headline: step baseline units", "headline: step rbn", "headline: step evolve",
        "headline: step behaviour"]
    ga = [ln for ln in captured.err.splitlines() if ln.startswith("evolve N=20 run 0: generation")]
    assert ga and all("the best of this generation on S_e = 2 trials each (paper's s" in ln for ln in ga)
    # its number is the best genome evaluated in that generation, not a survivor's older fitness
    gens = [json.loads(x) for x in (tmp_path / "evolve" / "N20_run0.jsonl").read_text().splitlines()[1:]]
    for line, gen in zip(ga, gens):
        best = min(gen["t_f"])
        shown = re.search(r"generation \d+: t_f ([0-9]+) s", line)
        assert (f"{best * 31 / 32:.0f}" == shown.group(1)) if best < 1e11 else shown is None, line


def test_report_export_and_status_read_the_folders_settings_and_refuse_a_flag_that_disagrees(
        tmp_path, capsys):
    """Before, a folder made with --set or --world was refused by report, export and status
    unless every override was typed again ("it differs in overrides, config")."""
    results = str(tmp_path / "made")
    made = ["--scale", "tiny", "--set", "networks=3", "--world", "trial_length_s=3",
            "--no-progress", "--results", results]
    assert main(["study", "rbn", *made]) == 0
    assert main(["study", "behaviour", *made]) == 0  # its units, stored last, carry no scale
    capsys.readouterr()
    for study in ("report", "export", "status"):
        assert main(["study", study, "--results", results]) == 0, capsys.readouterr().err
    out = capsys.readouterr().out
    assert "differs" not in out
    md = (tmp_path / "made" / "report" / "report.md").read_text()
    assert "scale `tiny`" in md and "trial_length_s" in md  # the folder's scale and override
    assert "(3 networks × E = 3)" in md  # and its --set networks=3
    import pandas as pd

    rbn = pd.read_csv(tmp_path / "made" / "units.csv").query("study == 'rbn'")
    assert rbn.network_index.nunique() == 3  # the folder's --set networks=3
    # repeating the folder's own settings is fine; another value is refused by name
    assert main(["study", "export", "--results", results, "--scale", "tiny", "--world",
                 "trial_length_s=3", "--set", "networks=3", "--profile", "argos"]) == 0
    capsys.readouterr()
    for flags, key in ((["--world", "trial_length_s=90"], "world trial_length_s"),
                       (["--world", "robots=10"], "world robots"),
                       (["--set", "networks=5"], "set networks"),
                       (["--profile", "paper"], "profile"), (["--seed", "2"], "seed"),
                       (["--scale", "quick"], "scale")):
        before = sorted(p.name for p in (tmp_path / "made").rglob("*"))
        assert main(["study", "report", "--results", results, *flags]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith(f"kilobot-swarm: error: {key} = "), err
        assert sorted(p.name for p in (tmp_path / "made").rglob("*")) == before
    # status may project another scale at the folder's rate
    assert main(["study", "status", "--results", results, "--scale", "paper"]) == 0
