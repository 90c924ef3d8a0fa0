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


def test_network_import_export_and_evaluate_with_the_files_states(tmp_path, capsys):
    from kilobot_controllers.boolean_network import BooleanNetwork

    rng = np.random.default_rng(0)
    net = BooleanNetwork.random(6, 2).replace(initial_states=rng.integers(0, 2, (20, 6)))
    txt = tmp_path / "parameters_rbn.txt"
    txt.write_text(net.to_authors_text())
    js, back = tmp_path / "net.json", tmp_path / "back.txt"
    assert main(["network", "--import", str(txt), "--out", str(js)]) == 0
    assert main(["network", "--network", str(js), "--export-authors", str(back)]) == 0
    assert back.read_text() == txt.read_text()
    stored = json.loads(js.read_text())["initial_states"]
    assert stored == net.initial_states.tolist()
    # evaluate runs the robots from the file's states: the engine given them says the same
    out = tmp_path / "run"
    assert main(["evaluate", "--controller", "bn", "--network", str(js), "--trials", "4",
                 "--seed", "2", "--out", str(out), *QUICK]) == 0
    from kilobot_controllers.specs import BNSpec
    from kilobot_sim.config import load_profile
    from kilobot_sim.engine import simulate

    cfg = load_profile("paper", trial_length_s=60)
    plain = BNSpec(net.replace(initial_states=None))
    rec = simulate(cfg, plain, 2, 4, initial_states=net.initial_states)
    assert not np.array_equal(rec.final_poses, simulate(cfg, plain, 2, 4).final_poses)
    rows = [r.split(",") for r in (out / "records.csv").read_text().splitlines()[1:]]
    by_robot = {(int(r[0]), int(r[1])): r[2] for r in rows}
    assert [by_robot[t, r] in ("1", "True", "true") for t in range(4) for r in range(20)] \
        == rec.found.ravel().tolist()
    res = json.loads((out / "results.json").read_text())
    assert res["fit_s"]["fraction_found"] == pytest.approx(rec.found.mean())
    # too few states for the robots: one line, exit 2
    capsys.readouterr()
    assert main(["network", "--import", str(txt), "--robots", "21", "--out", str(tmp_path / "x.json")]) == 2
    assert "at least 21" in capsys.readouterr().err and not (tmp_path / "x.json").exists()
    assert main(["network", "--nodes", "6", "--export-authors", str(tmp_path / "y.txt")]) == 2
    assert "--fixed-states" in capsys.readouterr().err
