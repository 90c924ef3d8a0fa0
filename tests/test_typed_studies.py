"""The studies' types: Strategy (its name, its columns, the one reader of old names), the GA
checkpoint's readers, the "never found" sentinel, and a store written before them read as it was.

tests/data/store-before-typed-studies was written by the code before strategies were columns
(a tiny study of every kind, one LMCRW grid value given as the integer 0):

    StudyRunner(out, make_scale("tiny", {"rho": [0, 0.45], "networks": 2}), "tiny", "argos", 1,
                Local(), progress=False, overrides={"trial_length_s": 60.0})
    then lmcrw_sweep(), rbn(), evolve(), behaviour(), the WAL folded into results.sqlite
"""
import json
import shutil
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from kilobot_sim.evolution import NEVER_FOUND_S, Checkpoint, never_found
from kilobot_sim.studies.runner import StudyRunner, make_scale
from kilobot_sim.studies.strategy import Strategy

OLD_STORE = Path(__file__).parent / "data" / "store-before-typed-studies"


@pytest.mark.parametrize("strategy, name, behaviour_key", [
    (Strategy.lmcrw(0.75, 1.8), "lmcrw(0.75,1.8)", None),
    (Strategy.lmcrw(0, 1.8), "lmcrw(0,1.8)", None),  # a grid value given as an integer
    (Strategy.lmcrw(0.0, 2.0), "lmcrw(0.0,2.0)", None),
    (Strategy.rbn(20, 3), "rbn(N=20,m=3)", "rbn/N=20/m=3"),
    (Strategy.ebn(30, 0), "ebn(N=30,run=0)", "ebn/N=30/run=0"),
])
def test_a_strategy_is_named_as_the_studies_always_named_it_and_its_old_name_reads_back(
        strategy, name, behaviour_key):
    assert strategy.name == name
    assert strategy.behaviour_key == behaviour_key
    back = Strategy.from_legacy_name(name)
    assert back == strategy and back.name == name
    assert Strategy.from_columns(strategy.columns()) == strategy


@pytest.mark.parametrize("name", ["lmcrw(0.75)", "rbn(N=20)", "ebn(N=20,m=1)", "bn(N=20)",
                                  "rbn/N=20/m=3", "lmcrw(0.750,1.8)", "rbn(N=20,m=3", ""])
def test_a_name_the_studies_never_wrote_is_refused(name):
    with pytest.raises(ValueError, match="expected"):
        Strategy.from_legacy_name(name)


def test_a_strategy_needs_exactly_its_kinds_parameters():
    with pytest.raises(ValueError, match="expected lmcrw parameters rho, alpha, got rho"):
        Strategy("lmcrw", rho=0.5)
    with pytest.raises(ValueError, match="expected a strategy kind"):
        Strategy("bn", nodes=20)
    with pytest.raises(ValueError,
                       match="expected rbn parameters nodes, network_index, got nodes, run"):
        Strategy("rbn", nodes=20, run=0)


def test_controllers_are_the_engines_requests():
    assert Strategy.lmcrw(0.75, 1.8).controller() == {"name": "lmcrw", "rho": 0.75, "alpha": 1.8}
    assert Strategy.rbn(20, 3).controller(seed=1) == {
        "name": "rbn", "nodes": 20, "network_seed": 1 * 1_000_003 + 20 * 1009 + 3}


def test_never_found_is_the_sentinel_the_ga_is_told():
    assert NEVER_FOUND_S == 1e12
    assert never_found(NEVER_FOUND_S) and never_found(np.inf) and never_found(np.nan)
    assert not never_found(1234.5)
    assert never_found(np.array([1.0, NEVER_FOUND_S, np.inf])).tolist() == [False, True, True]


def test_checkpoint_readers_take_the_whole_generations(tmp_path):
    src = OLD_STORE / "evolve" / "N20_run0.jsonl"
    ck = Checkpoint(src)
    lines = src.read_text().splitlines()
    assert ck.done() == len(lines) - 1 == 2
    assert ck.generations() == [json.loads(x) for x in lines[1:]]
    assert ck.best_genome() == json.loads(lines[-1])["best_genome"]
    # a line cut by a crash ends what is read: the generation before it holds the best genome
    cut = tmp_path / "cut.jsonl"
    cut.write_text("\n".join(lines[:2] + [lines[2][:40]]) + "\n")
    assert Checkpoint(cut).done() == 1
    assert Checkpoint(cut).best_genome() == json.loads(lines[1])["best_genome"]
    assert Checkpoint(tmp_path / "none.jsonl").done() == 0
    assert Checkpoint(tmp_path / "none.jsonl").best_genome() is None


class _Refuses:
    """A backend that fails the test if anything is run on it."""

    workers = 1

    def run(self, jobs, on_result, group=None, fits=True):
        raise AssertionError(f"recomputed {len(jobs)} units of a store written before the change")


def _rows(db: Path) -> list[tuple]:
    con = sqlite3.connect(db)
    try:
        return con.execute("SELECT key, study, strategy, evaluation, seed, t_f, result, config "
                           "FROM units ORDER BY key").fetchall()
    finally:
        con.close()


def test_a_store_written_before_strategies_were_columns_is_found_whole_and_read_equal(tmp_path):
    folder = tmp_path / "old"
    shutil.copytree(OLD_STORE, folder)
    before = _rows(folder / "results.sqlite")
    r = StudyRunner(folder, make_scale("tiny", {"rho": [0, 0.45], "networks": 2}), "tiny",
                    "argos", 1, _Refuses(), progress=False, overrides={"trial_length_s": 60.0})
    # every unit's key is the one the old code wrote: nothing is run again
    r.lmcrw_sweep()
    r.rbn()
    r.evolve()
    r.behaviour()
    rows = _rows(folder / "results.sqlite")
    assert [row[:6] for row in rows] == [row[:6] for row in before]
    assert [json.loads(row[7]) for row in rows] == [json.loads(row[7]) for row in before]
    # the old rows' strategies come from their names, the new columns stay empty
    sweep = {u["strategy"]: u["parameters"] for u in r.store.units("lmcrw-sweep")}
    assert sweep == {"lmcrw(0,1.8)": Strategy.lmcrw(0, 1.8),
                     "lmcrw(0.45,1.8)": Strategy.lmcrw(0.45, 1.8)}
    assert {u["parameters"] for u in r.store.units("evolve")} == {Strategy.ebn(20, 0)}
    assert {u["parameters"] for u in r.store.units("rbn")} == {Strategy.rbn(20, 0),
                                                             Strategy.rbn(20, 1)}
    from kilobot_sim.studies.export import rows as export_rows

    table = export_rows(r)
    assert len(table) == len([row for row in before if row[1] != "behaviour"])
    by_key = {row["key"]: row for row in table}
    zero = by_key["lmcrw-sweep/rho=0/alpha=1.8/e=0/S=2/id=a607c29bebca"]
    assert (zero["controller"], zero["rho"], zero["alpha"]) == ("lmcrw", 0.0, 1.8)
    ebn = by_key[next(k for k in by_key if k.startswith("evolve/"))]
    assert (ebn["controller"], ebn["nodes"], ebn["run"]) == ("ebn", 20, 0)
    assert np.isfinite(ebn["delta"])  # its behaviour unit is found by its network's key


def test_new_units_store_their_strategy_as_columns(tmp_path):
    from kilobot_sim.studies.store import ResultsStore

    store = ResultsStore(tmp_path / "r.sqlite")
    store.put("rbn/x", "rbn", Strategy.rbn(20, 3), 0, 1, {}, {}, {}, "v")
    store.put("behaviour/rbn/N=20/m=3", "behaviour", Strategy.rbn(20, 3), 0, 1, {}, {}, {}, "v")
    row = store.db.execute("SELECT strategy, controller, rho, alpha, nodes, network_index, run "
                           "FROM units WHERE study = 'rbn'").fetchone()
    assert row == ("rbn(N=20,m=3)", "rbn", None, None, 20, 3, None)
    assert [u["strategy"] for u in store.units("behaviour")] == ["rbn/N=20/m=3"]
    assert store.units("behaviour")[0]["parameters"] == Strategy.rbn(20, 3)
    store.put("lmcrw-sweep/y", "lmcrw-sweep", Strategy.lmcrw(0, 1.8), 0, 1, {}, {}, {}, "v")
    # untyped columns: the integer grid value stays the integer its name spells
    assert store.units("lmcrw-sweep")[0]["parameters"].name == "lmcrw(0,1.8)"


def test_an_old_store_merges_and_repairs_with_its_rows_read_as_before(tmp_path):
    from kilobot_sim.studies.runner import intact_unit
    from kilobot_sim.studies.store import ResultsStore, merge_stores, repair_store

    folder = tmp_path / "old"
    shutil.copytree(OLD_STORE, folder)
    before = _rows(folder / "results.sqlite")
    added = merge_stores([folder], tmp_path / "merged")
    assert sum(added.values()) == len(before)
    assert _rows(tmp_path / "merged" / "results.sqlite") == before
    assert (tmp_path / "merged" / "evolve" / "N20_run0.jsonl").read_text() == (
        OLD_STORE / "evolve" / "N20_run0.jsonl").read_text()
    # repair reads the old rows' records (without the strategy columns) and keeps every one
    kept, _ = repair_store(folder / "results.sqlite", intact_unit)
    assert kept == len(before)
    assert _rows(folder / "results.sqlite") == before
    store = ResultsStore(folder / "results.sqlite")
    assert {u["parameters"] for u in store.units("baseline")} == {Strategy.lmcrw(0.75, 1.8)}


def test_a_job_is_stored_and_sent_as_the_request_it_was():
    from kilobot_sim.jobs import Job
    from msg_tools.evaluate import request_of

    job = Job({"name": "bn", "genome": [0, 1, 2, 2, 1, 0]}, 7, 3, np.arange(2), "argos",
              {"trial_length_s": 60.0}, np.array([[0, 1], [1, 0]], np.uint8))
    data = job.as_dict()
    assert data == {"controller": {"name": "bn", "genome": [0, 1, 2, 2, 1, 0]}, "seed": 7,
                    "evaluation": 3, "trial_indices": [0, 1], "profile": "argos",
                    "overrides": {"trial_length_s": 60.0}, "initial_states": [[0, 1], [1, 0]]}
    assert Job.from_dict(json.loads(json.dumps({**data, "world": {}}))) == job
    sent = json.loads(request_of("u-1", job))
    assert {k: sent[k] for k in data} == data and sent["id"] == "u-1"
    unit = job.unit()
    assert unit.trials.tolist() == [0, 1] and unit.initial_states.tolist() == [[0, 1], [1, 0]]
