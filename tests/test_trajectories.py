"""Trajectories are the engine's trials: recorded poses end where simulate() ends them."""
import numpy as np
import pytest

from kilobot_controllers.specs import LMCRWSpec, rbn_spec
from kilobot_sim.commands.main import main
from kilobot_sim.config import ConfigError, load_profile
from kilobot_sim.engine import simulate
from kilobot_sim.trajectories import record


@pytest.mark.parametrize("profile", ["paper", "argos"])
@pytest.mark.parametrize("spec", [LMCRWSpec(0.75, 1.8), rbn_spec(20, 3)], ids=["lmcrw", "rbn"])
def test_recorded_trial_is_the_engines_trial(profile, spec):
    cfg = load_profile(profile, trial_length_s=90.0)
    rec = simulate(cfg, spec, 5, [2], evaluation=1)
    traj = record(cfg, spec, 5, 2, evaluation=1, every=7)  # 7 does not divide the steps
    assert np.array_equal(traj.poses[-1], rec.final_poses[0])
    assert np.array_equal(traj.first_passage_steps, rec.first_passage_steps[0])
    assert np.array_equal(traj.target, rec.targets[0])
    assert traj.steps[0] == 0 and traj.steps[-1] == cfg.n_steps
    assert np.all(np.diff(traj.steps)[:-1] == 7) and 1 <= np.diff(traj.steps)[-1] <= 7
    # every pose inside the arena; the robots moved
    assert (np.hypot(traj.poses[..., 0], traj.poses[..., 1]) < cfg.arena_radius_m).all()
    assert np.abs(traj.poses[-1, :, :2] - traj.poses[0, :, :2]).max() > 0.01


@pytest.mark.parametrize("profile", ["paper", "argos"])
def test_a_network_with_fixed_initial_states_records_the_engines_trial(profile):
    """A network file's fixed initial states (the authors' networks carry them) hold in
    `trajectories` as in `evaluate`: the same trial, not one drawn from the robots' own
    BN-init streams. Before one builder served both, trajectories ignored them."""
    from kilobot_controllers.specs import BNSpec

    cfg = load_profile(profile, trial_length_s=120.0)
    net = rbn_spec(20, 3).network
    fixed = np.random.default_rng(9).integers(0, 2, (cfg.robots, net.n_nodes))
    spec = BNSpec(net.replace(initial_states=fixed), source="fixed states")
    rec = simulate(cfg, spec, 5, [2])
    traj = record(cfg, spec, 5, 2, every=11)
    assert np.array_equal(traj.poses[-1], rec.final_poses[0])
    assert np.array_equal(traj.first_passage_steps, rec.first_passage_steps[0])
    drawn = simulate(cfg, rbn_spec(20, 3), 5, [2])  # the same network, states drawn
    assert not np.array_equal(drawn.final_poses[0], rec.final_poses[0])


def test_bad_every():
    with pytest.raises(ConfigError):
        record(load_profile("paper", trial_length_s=1.0), LMCRWSpec(0.75, 1.8), 1, 0, every=0)


def test_trajectories_command_writes_the_figures(tmp_path, capsys):
    out = tmp_path / "t"
    assert main(["trajectories", "--profile", "argos", "--set", "trial_length_s=60", "--every",
                 "20", "--coverage-trials", "2", "--animate", "--out", str(out)]) == 0
    written = capsys.readouterr().out.split()
    names = sorted(p.split("/")[-1] for p in written)
    assert names == ["lmcrw_coverage.png", "lmcrw_coverage.svg", "lmcrw_trial0.gif",
                     "lmcrw_trial0.png", "lmcrw_trial0.svg"]
    from PIL import Image

    gif = Image.open(out / "lmcrw_trial0.gif")
    assert gif.n_frames > 5
    assert main(["trajectories", "--every", "0", "--out", str(out)]) == 2


ANIMATE = ["trajectories", "--every", "3", "--animate", "--no-progress"]


def test_the_animation_keeps_to_its_frames_and_size(tmp_path, capsys):
    from PIL import Image

    out = tmp_path / "t"
    assert main([*ANIMATE, "--set", "trial_length_s=300", "--frames", "40", "--size", "3",
                 "--out", str(out)]) == 0  # 1000 steps, 334 records: more than 40 frames' worth
    gif = Image.open(out / "lmcrw_trial0.gif")
    assert gif.size == (240, 240) and 20 < gif.n_frames <= 40
    capsys.readouterr()
    assert main(["trajectories", "--frames", "40", "--out", str(out)]) == 2  # without --animate
    assert "frames" in capsys.readouterr().err


@pytest.mark.slow
def test_a_default_gif_stays_small(tmp_path):
    """Before, the GIF of one trial took 16 MB (antialiased, dithered, up to 300 frames).
    (Slow: it draws the default's 150 frames.)"""
    from PIL import Image

    out = tmp_path / "t"
    assert main([*ANIMATE, "--set", "trial_length_s=900", "--out", str(out)]) == 0
    gif = Image.open(out / "lmcrw_trial0.gif")  # the defaults: 150 frames of 4 inches
    assert gif.size == (320, 320) and 140 <= gif.n_frames <= 150
    assert (out / "lmcrw_trial0.gif").stat().st_size < 3e6
