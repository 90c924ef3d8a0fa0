"""The kilobot-swarm command: results, resume, and one-line errors for bad input."""
import json
import re
import subprocess
import sys

import numpy as np
import pytest

from kilobot_sim.commands.main import main

QUICK = ["--set", "trial_length_s=60", "--no-progress"]


def test_evaluate_writes_records_and_results(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["evaluate", "--controller", "lmcrw", "--trials", "30", "--seed", "4",
                 "--profile", "argos", "--out", str(out), *QUICK]) == 0
    printed = capsys.readouterr().out
    assert "t_f" in printed and "the paper's unit" in printed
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
    proc = subprocess.run([sys.executable, "-m", "kilobot_sim.commands", "evaluate", "--rho", "-3"],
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
    rec = simulate(load_profile("argos", trial_length_s=60), LMCRWSpec(0.3, 1.2), 2, 8)  # the default
    rows = np.loadtxt(out / "records.csv", delimiter=",", skiprows=1)
    assert np.array_equal(rows[:, 2].astype(bool), rec.found.ravel())
    assert np.allclose(rows[:, 3], rec.first_passage_s().ravel())


# ---- every subcommand: bad input is one line on stderr, exit 2, no traceback, nothing written --
# (args, a word the line must hold). Files: see bad_input_folder. Found by trying inputs at the
# command line; the ones marked in the issue gave tracebacks before (e.g. study --set sizes=20,
# --results /dev/null/x, a binary profile file, network --out /dev/null/x.json).
BAD_INPUTS = [
    ('evaluate --set sizes=20', 'sizes'),
    ('evaluate --set trial_length_s=abc', 'trial_length_s'),
    ('evaluate --set trial_length_s=-5', 'trial_length_s'),
    ('evaluate --set trial_length_s=1e400', 'trial_length_s'),
    ('evaluate --set trial_length_s=nan', 'trial_length_s'),
    ('evaluate --set =5', 'known key'),
    ('evaluate --set novalue', '--set'),
    ('evaluate --set robots=2.5', 'robots'),
    ('evaluate --set robots=[1,2]', 'robots'),
    ('evaluate --set robots={a', 'robots'),
    ('evaluate --seed -1', 'seed'),
    ('evaluate --seed 99999999999999999999999', 'seed'),
    ('evaluate --evaluation -1', 'evaluation'),
    ('evaluate --trials -5', 'trials'),
    ('evaluate --trials 99999999999', 'trials'),
    ('evaluate --threads 999', 'threads'),
    ('evaluate --rho nan', 'rho'),
    ('evaluate --rho inf', 'rho'),
    ('evaluate --alpha 0', 'alpha'),
    ('evaluate --alpha -inf', '--alpha'),
    ('evaluate --controller rbn --nodes 0', 'nodes'),
    ('evaluate --controller rbn --nodes -2', 'nodes'),
    ('evaluate --controller rbn --nodes 100000', 'nodes'),
    ('evaluate --controller rbn --network-seed -1', 'network_seed'),
    ('evaluate --controller rbn --network-seed 99999999999999999999999', 'network_seed'),
    ('evaluate --controller bn', 'network'),
    ('evaluate --controller bn --network bad_net.json', 'connections'),
    ('evaluate --controller bn --network empty.json', 'network'),
    ('evaluate --controller bn --network notjson.json', 'network'),
    ('evaluate --controller bn --network adir', 'network'),
    ('evaluate --controller ppo', '--controller'),
    ('evaluate --profile nosuch', 'profile'),
    ('evaluate --profile notjson.json', 'profile'),
    ('evaluate --profile missing.yaml', 'profile'),
    ('evaluate --profile empty.json', 'profile'),
    ('evaluate --fold right', '--fold'),
    ('evaluate --out /dev/null/x --trials 1 --set trial_length_s=1', 'out'),
    ('evaluate --trials abc', '--trials'),
    ('chaos --nodes 21', 'nodes'),
    ('chaos --nodes 0', 'nodes'),
    ('chaos --nodes 100000', 'nodes'),
    ('chaos --samples 0', 'network'),
    ('chaos --steps 0', 'network'),
    ('chaos --steps -1', 'network'),
    ('chaos --seed -1', 'network'),
    ('chaos --network missing.json', 'network'),
    ('chaos --network bad_net.json', 'connections'),
    ('chaos --network empty.json', 'network'),
    ('chaos --network-seed -1 --nodes 20', 'network-seed'),
    ('chaos --network adir', 'network'),
    ('network --nodes 21 --out n.json', 'nodes'),
    ('network --nodes 0 --out n.json', 'nodes'),
    ('network --nodes -4 --out n.json', 'nodes'),
    ('network --nodes 100000 --out n.json', 'nodes'),
    ('network --nodes 20 --network-seed -1 --out n.json', 'network-seed'),
    ('network --nodes 20 --out adir', 'out'),
    ('network --nodes 20 --out /dev/null/x.json', 'out'),
    ('network --nodes 20', '--out'),
    ('launch swarm --rho 1.5', 'rho'),
    ('launch swarm --nodes 21 --controller rbn', 'nodes'),
    ('launch swarm --robots 0', 'processes'),
    ('launch swarm --robots -3', 'processes'),
    ('launch swarm --processes 0', 'processes'),
    ('launch swarm --processes 50 --robots 20', 'processes'),
    ('launch swarm --trials 0', 'trials'),
    ('launch swarm --trials 100000000000000000000', 'trials'),
    ('evaluate --network bad_net.json', 'network'),
    ('evaluate --nodes 22', 'nodes'),
    ('evaluate --network-seed 3', 'network-seed'),
    ('evaluate --fold left', 'fold'),
    ('evaluate --controller rbn --rho 0.5', 'rho'),
    ('evaluate --controller rbn --alpha 1.5', 'alpha'),
    ('evaluate --trial 2', '--trial'),
    ('evaluate --out ""', 'out'),
    ('evaluate --profile ""', 'profile'),
    ('trajectories --nodes 22', 'nodes'),
    ('trajectories --trials 2', '--trials'),
    ('chaos --network-seed 3 --network bad_net.json', 'network-seed'),
    ('network --nodes 6 --robots 5 --out n.json', 'robots'),
    ('network --nodes 6 --states-seed 5 --out n.json', 'states-seed'),
    ('network --nod 6 --out n.json', '--nod'),
    ('study rbn --scale ""', 'scale'),
    ('study rbn --results ""', 'results'),
    ('study report --format parquet', 'format'),
    ('study rbn --out x.csv', 'out'),
    ('study status --workers 2', 'workers'),
    ('study merge a b --into m --baseline 0.75,1.8', 'baseline'),
    ('study rbn --scale tiny --set rho=[0.45,0.45]', 'rho'),
    ('study rbn --scale tiny --set sizes=[20,22,20]', 'sizes'),
    ('study rbn --scale tiny --set alpha=[1.8,1.80]', 'alpha'),
    ('study rbn --sca tiny', '--sca'),
    ('evaluate --controller bn --network extra_key.json', 'initial_state'),
    ('evaluate --controller bn --network wrong_nodes.json', 'nodes'),
    ('evaluate --profile partial.yaml', 'partial.yaml'),
    ('launch swarm --robots 5000 --processes 1', 'robots'),
    ('launch swarm --log adir', 'log'),
    ('launch swarm --log afile/evaluator.jsonl', 'log'),
    ('launch workers --workers 0', 'workers'),
    ('launch workers --workers 65', 'workers'),
    ('launch workers --first-worker -1', 'first-worker'),
    ('launch workers --profile nosuch', '--profile'),
    ('launch swarm --controller bn', 'network'),
    ('launch swarm --controller bn --network bad_net.json', 'connections'),
    ('launch swarm --trial-length-s -5', 'trial-length-s'),
    ('launch swarm --trial-length-s nan', 'trial-length-s'),
    ('launch swarm --reply-timeout-s 0', 'reply-timeout-s'),
    ('launch swarm --seed -1', 'seed'),
    ('launch swarm --network-seed -1 --controller rbn', 'network-seed'),
    ('launch swarm --alpha 3', 'alpha'),
    ('launch swarm --profile nosuch', '--profile'),
    ('launch swarm --robots abc', '--robots'),
    ('launch evolve --nodes 21', 'nodes'),
    ('launch evolve --nodes 0', 'nodes'),
    ('launch evolve --workers 0', 'workers'),
    ('launch evolve --workers 1000', 'workers'),
    ('launch evolve --generations 0', 'generations'),
    ('launch evolve --population 1', 'population'),
    ('launch evolve --trials-per-individual 0', 'trials_per_individual'),
    ('launch evolve --seed -1', 'seed'),
    ('launch evolve --trial-length-s -1', 'trial-length-s'),
    ('launch evolve --job-timeout-s 0', 'job-timeout-s'),
    ('launch evolve --checkpoint adir', 'checkpoint'),
    ('launch evolve --checkpoint notjson.json', 'checkpoint'),
    ('launch evolve --profile nosuch', '--profile'),
    ('launch nosuch', 'invalid choice'),
    ('study sweeps', 'study'),
    ('study rbn --seed -1', 'seed'),
    ('study rbn --set sizes=20', 'sizes'),
    ('study rbn --set sizes=[21]', 'sizes'),
    ('study rbn --set sizes=abc', 'sizes'),
    ('study rbn --set rho=0.5', 'rho'),
    ('study rbn --set networks=0', 'networks'),
    ('study rbn --set networks=abc', 'networks'),
    ('study rbn --set nosuch=1', 'nosuch'),
    ('study rbn --set evaluations=2', 'evaluations'),
    ('study rbn --set trials=-1', 'trials'),
    ('study rbn --set alpha=[3]', 'alpha'),
    ('study rbn --set rho=[[1]]', 'rho'),
    ('study rbn --scale huge', 'scale'),
    ('study rbn --workers -1', 'workers'),
    ('study rbn --workers 1000', 'workers'),
    ('study rbn --world trial_length_s=-1', 'trial_length_s'),
    ('study rbn --world nosuch=1', 'nosuch'),
    ('study rbn --world robots=abc', 'robots'),
    ('study rbn --profile nosuch', 'profile'),
    ('study rbn --results /dev/null/x', 'results'),
    ('study status --seed -1', 'seed'),
    ('study status --set sizes=20', 'sizes'),
    ('study rbn --seed abc', '--seed'),
    ('study rbn --set', '--set'),
    ('evaluate --profile list.yaml', 'profile'),
    ('evaluate --profile binary.yaml', 'profile'),
    ('evaluate --profile adir', 'profile'),
    ('evaluate --set trial_length_s=[1]', 'trial_length_s'),
    ('evaluate --set step_s=0', 'step_s'),
    ('evaluate --set robots=true', 'robots'),
    ('evaluate --out afile --trials 1', 'out'),
    ('evaluate --plot km.txt --trials 1', 'plot'),
    ('evaluate --plot afile/km.png --trials 1', 'plot'),
    ('trajectories --animate --frames 1', 'frames'),
    ('trajectories --animate --size 0.5', 'size'),
    ('evaluate --controller bn --network list.yaml', 'network'),
    ('evaluate --controller bn --network binary.yaml', 'network'),
    ('chaos --nodes 20 --samples 0', 'samples'),
    ('chaos --nodes 20 --steps 0', 'steps'),
    ('chaos --nodes 20 --seed -1', 'seed'),
    ('chaos --nodes 20 --samples 10000000', 'samples'),
    ('study rbn --set sizes=[]', 'sizes'),
    ('study rbn --set rho=[]', 'rho'),
    ('study rbn --set population=1', 'population'),
    ('study rbn --set generations=99999999999', 'generations'),
    ('study rbn --set rho=[true]', 'rho'),
    ('study rbn --set sizes=[20.0]', 'sizes'),
    ('study rbn --set trials=1.5', 'trials'),
    ('study rbn --set evaluations=true', 'evaluations'),
    ('study rbn --results afile', 'results'),
    ('study rbn --results badstore', 'results'),
    ('study rbn --world trial_length_s=[1]', 'trial_length_s'),
    ('study rbn --world robots=1e9', 'robots'),
    ('study rbn --set chaos_steps=0', 'chaos_steps'),
    ('study rbn --seed 99999999999999999999', 'seed'),
    ('study report --results nothing --seed -2', 'seed'),
    ('study rbn --profile list.yaml', 'profile'),
    ('launch swarm --controller bn --network list.yaml', 'network'),
    ('launch swarm --robots 500', 'robots'),
    ('launch swarm --rho nan', 'rho'),
    ('launch evolve --population 0', 'population'),
    ('launch evolve --trial-length-s 1e9', 'trial-length-s'),
    ('launch evolve --nodes 20 --seed 99999999999999999999999', 'seed'),
    # added for issue 21's battery of 300 (found by trying each at the command line: the
    # launch swarm options of another controller, --set profile=, launch evolve --population
    # 100000 and --world novalue naming --set were accepted or wrong before)
    ('evaluate --rho -0.1', 'rho'),
    ('evaluate --rho 1', 'rho'),
    ('evaluate --rho abc', '--rho'),
    ('evaluate --rho ""', '--rho'),
    ('evaluate --alpha 2.0001', 'alpha'),
    ('evaluate --alpha nan', 'alpha'),
    ('evaluate --alpha ""', '--alpha'),
    ('evaluate --seed ""', '--seed'),
    ('evaluate --seed 1.5', '--seed'),
    ('evaluate --seed 0x10', '--seed'),
    ('evaluate --evaluation abc', '--evaluation'),
    ('evaluate --evaluation 99999999999999999999999', 'evaluation'),
    ('evaluate --trials 0.5', '--trials'),
    ('evaluate --trials ""', '--trials'),
    ('evaluate --threads -1', 'threads'),
    ('evaluate --threads abc', '--threads'),
    ('evaluate --compat modern', '--compat'),
    ('evaluate --controller ""', '--controller'),
    ('evaluate --controller LMCRW', '--controller'),
    ('evaluate --set trial_length_s=', 'trial_length_s'),
    ('evaluate --set robots=-1', 'robots'),
    ('evaluate --set robots=100000', 'robots'),
    ('evaluate --set step_s=-0.1', 'step_s'),
    ('evaluate --set step_s=nan', 'step_s'),
    ('evaluate --set arena_radius_m=0', 'arena_radius_m'),
    ('evaluate --set arena_radius_m=-1', 'arena_radius_m'),
    ('evaluate --set trial_length_s=inf', 'trial_length_s'),
    ('evaluate --set profile=argos', 'profile'),
    ('evaluate --set Robots=20', 'Robots'),
    ('evaluate --set detection=radar', 'detection'),
    ('evaluate --set segment_end=sometimes', 'segment_end'),
    ('evaluate --set wall_segments=-1', 'wall_segments'),
    ('evaluate --set physics_substeps=0', 'physics_substeps'),
    ('evaluate --set collision_iterations=-1', 'collision_iterations'),
    ('evaluate --set robot_mass_kg=0', 'robot_mass_kg'),
    ('evaluate --set kilo_ticks_per_s=0', 'kilo_ticks_per_s'),
    ('evaluate --set compat=old', 'compat'),
    ('evaluate --set turn_duration=never', 'turn_duration'),
    ('evaluate --set target_placement=nowhere', 'target_placement'),
    ('evaluate --set wheel_bias_sd_m_per_s=-1', 'wheel_bias_sd_m_per_s'),
    ('evaluate --set body_radius_m=1', 'body radii'),
    ('evaluate --out afile/sub --trials 1', 'out'),
    ('evaluate --profile afile', 'profile'),
    ('evaluate --controller bn --network ""', 'network'),
    ('evaluate --controller bn --network afile', 'network'),
    ('evaluate --controller rbn --nodes abc', '--nodes'),
    ('evaluate --controller rbn --nodes 19', 'nodes'),
    ('evaluate --controller rbn --nodes 1', 'nodes'),
    ('evaluate --controller lmcrw --fold pairwise', 'fold'),
    ('evaluate extra', 'extra'),
    ('evaluate --trials 5 --trials', '--trials'),
    ('evaluate --no-progress=yes', '--no-progress'),
    ('evaluate --set trial_length_s=60 --profile nosuch', 'profile'),
    ('evaluate --network-seed -5 --controller rbn', 'network_seed'),
    ('evaluate --set =', 'known key'),
    ('evaluate --set trial_length_s==5', 'trial_length_s'),
    ('evaluate --controller bn --network wrong_nodes.json --nodes 20', 'nodes'),
    ('evaluate --set lmcrw_step_scale_kilo_ticks=0', 'lmcrw_step_scale_kilo_ticks'),
    ('chaos --nodes abc', '--nodes'),
    ('chaos --nodes 20 --network-seed abc', '--network-seed'),
    ('chaos --nodes 20 --fold right', '--fold'),
    ('chaos --nodes 20 --steps abc', '--steps'),
    ('chaos --nodes 20 --samples -5', 'samples'),
    ('chaos --network ""', 'network'),
    ('chaos --network afile', 'network'),
    ('chaos --network notjson.json', 'network'),
    ('chaos --network list.yaml', 'network'),
    ('chaos --network binary.yaml', 'network'),
    ('chaos --nodes 20 --steps 10000000000', 'steps'),
    ('chaos --nodes 20 extra', 'extra'),
    ('chaos --nodes 20 --seed 99999999999999999999999', 'seed'),
    ('chaos --nodes 20 --network wrong_nodes.json', 'nodes'),
    ('chaos --nodes 1', 'nodes'),
    ('chaos --nodes ""', '--nodes'),
    ('network --out n.json', 'nodes'),
    ('network --nodes 20 --out ""', 'out'),
    ('network --nodes 20 --out afile/n.json', 'out'),
    ('network --nodes 20 --fixed-states 0 --out n.json', 'fixed-states'),
    ('network --nodes 20 --fixed-states -1 --out n.json', 'fixed-states'),
    ('network --nodes 20 --fixed-states 100000 --out n.json', 'fixed-states'),
    ('network --nodes 20 --fold right --out n.json', '--fold'),
    ('network --import missing.txt --out n.json', 'import'),
    ('network --import afile --out n.json', 'afile'),
    ('network --import adir --out n.json', 'import'),
    ('network --import binary.yaml --out n.json', 'import'),
    ('network --network missing.json --out n.json', 'network'),
    ('network --network bad_net.json --export-authors x.txt', 'connections'),
    ('network --nodes 20 --import afile --out n.json', '--import'),
    ('network --nodes 20 --export-authors ""', 'export-authors'),
    ('network --nodes 20 --export-authors adir', 'export-authors'),
    ('network --nodes 20 --export-authors /dev/null/x.txt', 'export-authors'),
    ('network --nodes abc --out n.json', '--nodes'),
    ('network --nodes 20 --network-seed abc --out n.json', '--network-seed'),
    ('network --nodes 20 --states-seed -1 --fixed-states 20 --out n.json', 'states-seed'),
    ('network --nodes 20 --out n.json extra', 'extra'),
    ('network --network extra_key.json --out n.json', 'initial_state'),
    ('network --network wrong_nodes.json --out n.json', 'nodes'),
    ('network --network empty.json --out n.json', 'network'),
    ('trajectories --rho 1.5', 'rho'),
    ('trajectories --alpha 0', 'alpha'),
    ('trajectories --trial -1', 'trial'),
    ('trajectories --trial abc', '--trial'),
    ('trajectories --every 0', 'every'),
    ('trajectories --every -3', 'every'),
    ('trajectories --coverage-trials -1', 'coverage-trials'),
    ('trajectories --coverage-trials 99999999999', 'coverage-trials'),
    ('trajectories --profile nosuch', 'profile'),
    ('trajectories --set robots=0', 'robots'),
    ('trajectories --set nosuch=1', 'nosuch'),
    ('trajectories --out ""', 'out'),
    ('trajectories --out afile', 'out'),
    ('trajectories --out /dev/null/x', 'out'),
    ('trajectories --controller bn', 'network'),
    ('trajectories --controller bn --network bad_net.json', 'connections'),
    ('trajectories --controller rbn --nodes 21', 'nodes'),
    ('trajectories --seed -1', 'seed'),
    ('trajectories --evaluation -1', 'evaluation'),
    ('trajectories --every 99999999999', 'every'),
    ('trajectories --network-seed 3', 'network-seed'),
    ('trajectories --fold left', 'fold'),
    ('trajectories --profile ""', 'profile'),
    ('trajectories --set trial_length_s=-1', 'trial_length_s'),
    ('trajectories extra', 'extra'),
    ('study', 'study'),
    ('study ""', 'study'),
    ('study RBN', 'RBN'),
    ('study rbn --shard 3/2', 'shard'),
    ('study rbn --shard abc', 'shard'),
    ('study rbn --shard 1/0', 'shard'),
    ('study rbn --shard ""', 'shard'),
    ('study rbn --shard 1/2/3', 'shard'),
    ('study rbn --baseline 1.5,1.8', 'baseline'),
    ('study rbn --baseline 0.75', 'baseline'),
    ('study rbn --baseline abc,def', 'baseline'),
    ('study rbn --baseline 0.75,3', 'baseline'),
    ('study rbn --baseline ""', 'baseline'),
    ('study rbn --format csv', 'format'),
    ('study export --format xlsx', 'format'),
    ('study export --out ""', 'out'),
    ('study merge', 'into'),
    ('study merge a b', 'into'),
    ('study merge missing1 missing2 --into m', 'missing1'),
    ('study merge --into m', 'merge'),
    ('study rbn extra_folder', 'extra_folder'),
    ('study rbn --into x', 'into'),
    ('study repair --results missing', 'missing'),
    ('study repair --results afile', 'results'),
    ('study status --scale huge', 'scale'),
    ('study report --results missing', 'results.sqlite'),
    ('study behaviour --set nosuch=1', 'nosuch'),
    ('study evolve --set population=0', 'population'),
    ('study evolve --set generations=0', 'generations'),
    ('study lmcrw-sweep --set rho=[1.0]', 'rho'),
    ('study lmcrw-sweep --set alpha=[0]', 'alpha'),
    ('study lmcrw-sweep --set rho=[0.5,0.5]', 'rho'),
    ('study lmcrw-sweep --set rho=abc', 'rho'),
    ('study lmcrw-sweep --world step_s=0', 'step_s'),
    ('study headline --workers abc', 'workers'),
    ('study all --workers -2', 'workers'),
    ('study all --scale ""', 'scale'),
    ('study reproduction --seed -1', 'seed'),
    ('study rbn --world =1', 'known key'),
    ('study rbn --world novalue', '--world'),
    ('study rbn --profile ""', 'profile'),
    ('study rbn --profile adir', 'profile'),
    ('study rbn --profile binary.yaml', 'profile'),
    ('study rbn --set networks=-1', 'networks'),
    ('study rbn --set networks=1e9', 'networks'),
    ('study rbn --set trials=0', 'trials'),
    ('study rbn --set trials=true', 'trials'),
    ('study rbn --set networks=[1]', 'networks'),
    ('study behaviour --set chaos_steps=-1', 'chaos_steps'),
    ('study rbn --results adir/../afile', 'results'),
    ('study export --format ""', 'format'),
    ('study rbn --workers 1.5', 'workers'),
    ('study rbn --workers ""', 'workers'),
    ('study rbn --seed ""', '--seed'),
    ('study rbn --seed 1e3', '--seed'),
    ('study export --results missing', 'results.sqlite'),
    ('study merge afile adir --into m', 'afile'),
    ('study rbn --no-progress=1', '--no-progress'),
    ('launch', 'launch'),
    ('launch swarm extra', 'extra'),
    ('launch swarm --rho -0.5', 'rho'),
    ('launch swarm --rho abc', 'rho'),
    ('launch swarm --alpha 0', 'alpha'),
    ('launch swarm --alpha nan', 'alpha'),
    ('launch swarm --controller ppo', 'controller'),
    ('launch swarm --controller ""', 'controller'),
    ('launch swarm --controller rbn --nodes 0', 'nodes'),
    ('launch swarm --controller rbn --nodes abc', 'nodes'),
    ('launch swarm --network bad_net.json', 'network'),
    ('launch swarm --controller bn --network ""', 'network'),
    ('launch swarm --controller bn --network adir', 'network'),
    ('launch swarm --controller bn --network notjson.json', 'network'),
    ('launch swarm --processes -1', 'processes'),
    ('launch swarm --processes abc', 'processes'),
    ('launch swarm --trials -1', 'trials'),
    ('launch swarm --trials abc', 'trials'),
    ('launch swarm --seed abc', 'seed'),
    ('launch swarm --seed 99999999999999999999999', 'seed'),
    ('launch swarm --profile ""', 'profile'),
    ('launch swarm --profile ARGOS', 'profile'),
    ('launch swarm --trial-length-s abc', 'trial'),
    ('launch swarm --trial-length-s inf', 'trial-length-s'),
    ('launch swarm --trial-length-s 1e9', 'trial-length-s'),
    ('launch swarm --reply-timeout-s -1', 'reply-timeout-s'),
    ('launch swarm --reply-timeout-s 99999', 'reply-timeout-s'),
    ('launch swarm --reply-timeout-s nan', 'reply-timeout-s'),
    ('launch swarm --log ""', 'log'),
    ('launch swarm --log /dev/null/x.jsonl', 'log'),
    ('launch swarm --network-seed 3', 'network-seed'),
    ('launch swarm --nodes 22', 'nodes'),
    ('launch swarm --json=1', '--json'),
    ('launch evolve --nodes abc', 'nodes'),
    ('launch evolve --nodes -2', 'nodes'),
    ('launch evolve --workers -1', 'workers'),
    ('launch evolve --workers abc', 'workers'),
    ('launch evolve --generations -1', 'generations'),
    ('launch evolve --generations 99999999999', 'generations'),
    ('launch evolve --population abc', 'population'),
    ('launch evolve --population 100000', 'population'),
    ('launch evolve --trials-per-individual -1', 'trials_per_individual'),
    ('launch evolve --trials-per-individual abc', 'trials'),
    ('launch evolve --seed abc', 'seed'),
    ('launch evolve --profile ""', 'profile'),
    ('launch evolve --trial-length-s nan', 'trial-length-s'),
    ('launch evolve --trial-length-s abc', 'trial'),
    ('launch evolve --fixed-trials maybe', 'maybe'),
    ('launch evolve --job-timeout-s -1', 'job-timeout-s'),
    ('launch evolve --job-timeout-s nan', 'job-timeout-s'),
    ('launch evolve --checkpoint ""', 'checkpoint'),
    ('launch evolve --checkpoint /dev/null/x.jsonl', 'checkpoint'),
    ('launch evolve --checkpoint afile/ck.jsonl', 'checkpoint'),
    ('launch evolve --checkpoint binary.yaml', 'checkpoint'),
    ('launch evolve --rho 0.5', '--rho'),
    ('launch workers --workers abc', 'workers'),
    ('launch workers --workers -1', 'workers'),
    ('launch workers --first-worker abc', 'first'),
    ('launch workers --first-worker 99999999999', 'first-worker'),
    ('launch workers --profile ""', 'profile'),
    ('launch workers extra', 'extra'),
    ('launch workers --robots 20', '--robots'),
    ('launch swarm --keep-logs=1', '--keep-logs'),
    ('launch evolve --json', '--json'),
    ('nosuch', 'nosuch'),
    ('evaluat', 'evaluat'),
    ('--nosuch', 'command'),
    ('study rbn --shard -1/2', 'shard'),
    ('study export --results badstore --out x.csv', 'results'),
]


@pytest.fixture
def bad_input_folder(tmp_path, monkeypatch):
    (tmp_path / "bad_net.json").write_text(json.dumps({"format": "kilobot-boolean-network/1"}))
    (tmp_path / "empty.json").write_text("")
    (tmp_path / "notjson.json").write_text("{")
    (tmp_path / "list.yaml").write_text("- [1\n")
    (tmp_path / "binary.yaml").write_bytes(b"\x00\xff\xfe")
    (tmp_path / "afile").write_text("hi\n")
    (tmp_path / "adir").mkdir()
    from kilobot_controllers.boolean_network import BooleanNetwork

    net = BooleanNetwork.random(20, 3).to_dict()
    (tmp_path / "extra_key.json").write_text(json.dumps({**net, "initial_state": [[0] * 20]}))
    (tmp_path / "wrong_nodes.json").write_text(json.dumps({**net, "nodes": 22}))
    (tmp_path / "partial.yaml").write_text("robots: 20\n")
    (tmp_path / "badstore").mkdir()
    (tmp_path / "badstore" / "results.sqlite").write_text("garbage\n")
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _tree(root):
    return sorted((str(p.relative_to(root)), p.stat().st_size, p.stat().st_mtime_ns)
                  for p in root.rglob("*"))


def test_the_table_covers_every_subcommand():
    assert len(BAD_INPUTS) >= 300
    heads = {" ".join(a.split()[:2]) if a.startswith("launch") else a.split()[0]
             for a, _ in BAD_INPUTS}
    assert heads >= {"evaluate", "chaos", "network", "trajectories", "launch swarm",
                     "launch evolve", "launch workers", "study"}
    from kilobot_sim.commands.study import CHOICES

    studies = {a.split()[1] for a, _ in BAD_INPUTS if a.startswith("study ")}
    assert studies >= set(CHOICES), set(CHOICES) - studies


@pytest.mark.parametrize("args, key", BAD_INPUTS, ids=[a for a, _ in BAD_INPUTS])
def test_bad_input_anywhere_gives_one_line_and_exit_2(bad_input_folder, capsys, args, key):
    import shlex

    before = _tree(bad_input_folder)
    try:
        rc = main(shlex.split(args))
    except SystemExit as exc:  # argparse's own errors
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err and key in err, err
    assert _tree(bad_input_folder) == before


@pytest.mark.parametrize("damage", ["zero bytes", "truncated", "garbage"])
def test_a_damaged_chunk_is_run_again_to_the_same_records(tmp_path, damage):
    out = tmp_path / "run"
    args = ["evaluate", "--trials", "50", "--seed", "5", "--out", str(out), *QUICK]
    assert main(args) == 0
    first = (out / "records.csv").read_text()
    chunk = sorted((out / "chunks").iterdir())[1]
    data = chunk.read_bytes()
    chunk.write_bytes({"zero bytes": b"", "truncated": data[: len(data) // 2],
                       "garbage": b"PK\x03\x04" + bytes(200)}[damage])
    (out / "records.csv").unlink()
    assert main(args) == 0
    assert (out / "records.csv").read_text() == first
    assert chunk.read_bytes() == data  # written again, whole


def test_a_chunk_of_another_run_is_refused_and_nothing_is_written(tmp_path, capsys):
    mine, other = tmp_path / "mine", tmp_path / "other"
    base = ["evaluate", "--trials", "50", *QUICK]
    assert main([*base, "--seed", "5", "--out", str(mine)]) == 0
    assert main([*base, "--seed", "6", "--out", str(other)]) == 0
    capsys.readouterr()
    chunk = sorted((mine / "chunks").iterdir())[1]
    chunk.write_bytes((other / "chunks" / chunk.name).read_bytes())
    (mine / "records.csv").unlink()
    before = sorted((p.name, p.stat().st_mtime_ns) for p in mine.rglob("*"))
    assert main([*base, "--seed", "5", "--out", str(mine)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "belongs to run" in err
    assert sorted((p.name, p.stat().st_mtime_ns) for p in mine.rglob("*")) == before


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

    cfg = load_profile("argos", trial_length_s=60)  # evaluate's default profile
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


def test_every_option_of_every_command_has_help_and_shows_its_default():
    from kilobot_sim.commands.main import build_parser
    from kilobot_sim.commands.options import every_parser

    parsers = list(every_parser(build_parser()))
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


@pytest.mark.parametrize("kind, own, other, takers", [
    ("merge", "--into", "--workers", "study rbn"),
    ("status", "--results", "--shard", "study headline"),
    ("export", "--format", "--verbose", "study all"),
    ("reproduction", "--workers", "--shard", "study lmcrw-sweep"),
    ("repair", "--results", "--scale", "study report"),
])
def test_each_study_kind_lists_only_its_own_options_and_refuses_another_kinds(
        capsys, kind, own, other, takers):
    """`study <kind>` is a subcommand: its --help lists what it uses, and an option of another
    kind is refused in one line that names the kinds that take it."""
    from kilobot_sim.commands.main import build_parser
    from kilobot_sim.commands.options import every_parser

    parser = next(p for p in every_parser(build_parser()) if p.prog == f"kilobot-swarm study {kind}")
    text = parser.format_help()
    assert own in text and other not in text
    with pytest.raises(SystemExit) as exc:
        main(["study", kind, own, "x", other, "1"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.count("\n") == 1, err
    assert f"unrecognized arguments: {other}" in err and f"({other} is an option of " in err
    assert takers in err and f"study {kind}," not in err and f"study {kind} only" not in err


@pytest.mark.parametrize("argv, hint", [
    (["evalute"], "did you mean evaluate?"),
    (["evaluate", "--trails", "3"], "did you mean --trials?"),
    (["study", "rbm"], "did you mean rbn?"),
    (["evaluate", "--set", "trial_lenght_s=60"], "did you mean trial_length_s?"),
    (["study", "rbn", "--set", "netwroks=3"], "did you mean networks?"),
])
def test_a_mistyped_command_option_or_key_gets_a_suggestion(argv, hint, tmp_path, monkeypatch,
                                                            capsys):
    # in this process: the console script's exit code and stderr are test_console_script_...'s
    monkeypatch.chdir(tmp_path)
    try:
        rc = main([*argv, "--no-progress"])
    except SystemExit as exc:  # argparse's own errors
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2 and hint in err and len(err.strip().splitlines()) == 1
    assert "Traceback" not in err and not any(tmp_path.iterdir())


@pytest.mark.parametrize("module", ["kilobot_sim.commands.main", "kilobot_sim.nodes.simulator",
                                    "kilobot_sim.nodes.controller", "kilobot_sim.nodes.evaluator",
                                    "kilobot_sim.nodes.ga_driver", "kilobot_sim.nodes.worker"])
def test_version_everywhere(module, capsys):
    """Each executable's main() (in this process: the ROS layer starts the nodes as processes)."""
    import importlib

    from kilobot_sim._version import VERSION

    entry = importlib.import_module(module).main
    with pytest.raises(SystemExit) as exc:
        entry(["--version"] if module == "kilobot_sim.commands.main" else [module, "--version"])
    assert exc.value.code in (0, None) and capsys.readouterr().out.strip().endswith(VERSION)


def test_evaluate_prints_the_profile_beside_every_number(tmp_path, capsys):
    assert main(["evaluate", "--trials", "5", "--out", str(tmp_path / "r"), *QUICK]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if "t_f" in ln or "found" in ln]
    assert lines and all("profile argos" in ln for ln in lines)  # the default
    # every t_f is followed by its unit, and the unit is said once
    text = "\n".join(lines)
    assert re.findall(r"t_f = [0-9.]+ s\b", text) and not re.findall(r"t_f = [0-9.]+(?! s)\b", text)
    assert "s = the paper's unit" in text and "kilo-tick" not in text


def test_evaluate_gives_t_f_with_a_bootstrap_interval_around_it(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["evaluate", "--trials", "12", "--seed", "2", "--out", str(out), *QUICK]) == 0
    printed = capsys.readouterr().out
    low, high = map(float, re.search(r"95% interval \[([0-9.]+), ([0-9.]+)\]", printed).groups())
    fit = json.loads((out / "results.json").read_text())["fit_paper_s"]
    assert low < fit["t_f"] < high
    assert fit["t_f_ci95"]["low"] == pytest.approx(low, abs=0.5) and fit["t_f_ci95"]["trials"] == 12


def test_evaluate_json_prints_only_json_and_plot_writes_the_survival_panel(tmp_path, capsys):
    plot = tmp_path / "figs" / "km.png"
    out = tmp_path / "r"
    assert main(["evaluate", "--trials", "5", "--out", str(out), "--json", "--plot", str(plot),
                 *QUICK]) == 0
    captured = capsys.readouterr()
    data = json.loads(captured.out)  # the whole of stdout is one JSON object
    assert data["fit_paper_s"]["t_f"] == json.loads((out / "results.json").read_text())["fit_paper_s"]["t_f"]
    assert data["config"]["profile"] == "argos" and data["plot"] == str(plot)
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and list(plot.parent.iterdir()) == [plot]


def test_choosing_the_paper_profile_says_what_it_is(tmp_path, capsys):
    assert main(["evaluate", "--trials", "2", "--profile", "paper", "--out", str(tmp_path / "r"),
                 *QUICK]) == 0
    note = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("profile paper")]
    assert len(note) == 1 and "paper's text" in note[0] and "argos" in note[0]
    assert main(["evaluate", "--trials", "2", "--out", str(tmp_path / "a"), *QUICK]) == 0
    assert "profile paper" not in capsys.readouterr().err
