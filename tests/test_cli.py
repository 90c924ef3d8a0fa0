"""The kilobot-swarm command: results, resume, and one-line errors for bad input."""
import json
import subprocess
import sys

import numpy as np
import pytest

from kilobot_sim.cli import main

QUICK = ["--set", "trial_length_s=60", "--no-progress"]


def test_evaluate_writes_records_and_results(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["evaluate", "--controller", "lmcrw", "--trials", "30", "--seed", "4",
                 "--profile", "argos", "--out", str(out), *QUICK]) == 0
    printed = capsys.readouterr().out
    assert "t_f" in printed and "paper unit" in printed
    res = json.loads((out / "results.json").read_text())
    assert res["seed"] == 4 and res["config"]["trial_length_s"] == 60
    assert set(res["fit_s"]) >= {"t_f", "lambda", "k", "fraction_found", "mle_t_f"}
    lines = (out / "records.csv").read_text().splitlines()
    assert lines[0].startswith("trial,robot,found,first_passage_s")
    assert len(lines) == 1 + 30 * 20
    assert (out / "config.yaml").is_file()


def test_resume_reuses_finished_chunks_and_gives_the_same_result(tmp_path):
    out = tmp_path / "run"
    args = ["evaluate", "--controller", "rbn", "--nodes", "20", "--trials", "60", "--seed", "3",
            "--out", str(out), *QUICK]
    assert main(args) == 0
    first = (out / "records.csv").read_text()
    chunks = sorted((out / "chunks").iterdir())
    assert len(chunks) == 3
    # as if interrupted during the last chunk: its file and the final outputs are missing
    chunks[-1].unlink()
    (out / "records.csv").unlink()
    (out / "results.json").unlink()
    stamp = chunks[0].stat().st_mtime_ns
    assert main(args) == 0
    assert (out / "records.csv").read_text() == first
    assert chunks[0].stat().st_mtime_ns == stamp  # reused, not recomputed


def test_a_folder_of_another_run_is_refused_untouched(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["evaluate", "--trials", "5", "--out", str(out), *QUICK]) == 0
    before = (out / "results.json").read_text()
    assert main(["evaluate", "--trials", "5", "--seed", "9", "--out", str(out), *QUICK]) == 2
    assert "differs in seed" in capsys.readouterr().err
    assert (out / "results.json").read_text() == before


@pytest.mark.parametrize("args, key", [
    (["--rho", "1.0"], "rho"),
    (["--alpha", "2.5"], "alpha"),
    (["--controller", "rbn", "--nodes", "21"], "nodes"),
    (["--controller", "bn", "--network", "missing.json"], "network"),
    (["--set", "arena_wall=1"], "arena_wall"),
    (["--set", "robots=0"], "robots"),
    (["--trials", "0"], "trials"),
    (["--threads", "0"], "threads"),
])
def test_bad_input_one_line_exit_2_nothing_written(tmp_path, capsys, args, key):
    out = tmp_path / "run"
    assert main(["evaluate", "--out", str(out), *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and key in err and "Traceback" not in err
    assert not out.exists()


def test_bad_genome_file(tmp_path, capsys):
    net = tmp_path / "net.json"
    net.write_text(json.dumps({"format": "kilobot-boolean-network/1", "connections": [[0, 3], [1, 1]],
                               "gates": [[0], [1]]}))
    assert main(["evaluate", "--controller", "bn", "--network", str(net), "--out",
                 str(tmp_path / "r")]) == 2
    assert "connections" in capsys.readouterr().err


def test_console_script_exit_code_and_single_line():
    proc = subprocess.run([sys.executable, "-m", "kilobot_sim.cli", "evaluate", "--rho", "-3"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "rho" in proc.stderr


def test_chaos_and_network_commands(tmp_path, capsys):
    path = tmp_path / "net.json"
    assert main(["network", "--nodes", "20", "--network-seed", "3", "--out", str(path)]) == 0
    capsys.readouterr()
    assert main(["chaos", "--network", str(path), "--steps", "2000"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["nodes"] == 20 and -1 / 20 <= data["delta"] <= 1
    assert main(["chaos", "--nodes", "20", "--network-seed", "3", "--steps", "2000"]) == 0
    assert json.loads(capsys.readouterr().out)["delta"] == pytest.approx(data["delta"])
    assert main(["chaos"]) == 2


def test_records_match_the_engine(tmp_path):
    from kilobot_controllers.specs import LMCRWSpec
    from kilobot_sim.config import load_profile
    from kilobot_sim.engine import simulate

    out = tmp_path / "run"
    assert main(["evaluate", "--trials", "8", "--seed", "2", "--rho", "0.3", "--alpha", "1.2",
                 "--out", str(out), *QUICK]) == 0
    rec = simulate(load_profile("paper", trial_length_s=60), LMCRWSpec(0.3, 1.2), 2, 8)
    rows = np.loadtxt(out / "records.csv", delimiter=",", skiprows=1)
    assert np.array_equal(rows[:, 2].astype(bool), rec.found.ravel())
    assert np.allclose(rows[:, 3], rec.first_passage_s().ravel())


def _all_parsers(parser):
    import argparse

    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from _all_parsers(sub)


def test_every_option_of_every_command_has_help_and_shows_its_default():
    from kilobot_sim.cli import build_parser

    parsers = list(_all_parsers(build_parser()))
    assert {p.prog for p in parsers} >= {"kilobot-swarm evaluate", "kilobot-swarm launch swarm",
                                         "kilobot-swarm launch evolve", "kilobot-swarm study"}
    for p in parsers:
        for action in p._actions:
            assert action.help, f"{p.prog} {action.option_strings or action.dest}: no help"
        text = p.format_help()
        for action in p._actions:
            if action.option_strings and action.default not in (None, False, "", "==SUPPRESS=="):
                assert f"(default: {action.default})" in " ".join(text.split()), \
                    f"{p.prog} {action.option_strings}"


@pytest.mark.parametrize("argv, hint", [
    (["evalute"], "did you mean evaluate?"),
    (["evaluate", "--trails", "3"], "did you mean --trials?"),
    (["study", "rbm"], "did you mean rbn?"),
    (["evaluate", "--set", "trial_lenght_s=60"], "did you mean trial_length_s?"),
    (["study", "rbn", "--set", "netwroks=3"], "did you mean networks?"),
])
def test_a_mistyped_command_option_or_key_gets_a_suggestion(argv, hint, tmp_path):
    out = subprocess.run([sys.executable, "-m", "kilobot_sim.cli", *argv, "--no-progress"],
                         capture_output=True, text=True, timeout=120, cwd=tmp_path,
                         env={**__import__("os").environ,
                              "PYTHONPATH": str(__import__("pathlib").Path(__file__).parent.parent)})
    assert out.returncode == 2 and hint in out.stderr and len(out.stderr.strip().splitlines()) == 1
    assert "Traceback" not in out.stderr and not any(tmp_path.iterdir())


@pytest.mark.parametrize("module", ["kilobot_sim.cli", "kilobot_sim.nodes.simulator",
                                    "kilobot_sim.nodes.controller", "kilobot_sim.nodes.evaluator",
                                    "kilobot_sim.nodes.ga_driver"])
def test_version_everywhere(module):
    from kilobot_sim._version import VERSION

    out = subprocess.run([sys.executable, "-m", module, "--version"], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip().endswith(VERSION)


def test_evaluate_prints_the_profile_beside_every_number(tmp_path, capsys):
    assert main(["evaluate", "--trials", "5", "--out", str(tmp_path / "r"), *QUICK]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if "t_f" in ln or "found" in ln]
    assert lines and all("profile paper" in ln for ln in lines)
