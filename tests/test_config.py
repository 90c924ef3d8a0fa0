"""Profiles load; bad values are refused with one sentence naming key, value and range; every
key changes the model, or is refused where it has no effect."""
import numpy as np
import pytest

from kilobot_controllers.specs import LMCRWSpec
from kilobot_sim.config import ACTIVE_WHEN, SCHEMA, ConfigError, load_profile
from kilobot_sim.engine import simulate


def test_profiles_load_with_their_numbers():
    paper, argos = load_profile("paper"), load_profile("argos")
    assert paper.kilo_ticks_per_step == 1 and paper.n_steps == 96_000
    assert argos.kilo_ticks_per_step == pytest.approx(3.1) and argos.n_steps == 30_000
    assert argos.kilo_ticks_at(11) == 34 and paper.kilo_ticks_at(11) == 11
    assert paper.arena_radius_m == 0.45 and argos.arena_radius_m == 0.47
    assert argos.target_is_obstacle and not paper.target_is_obstacle
    assert set(argos.to_dict()) == set(SCHEMA)  # argos uses every mode that has keys
    assert set(SCHEMA) - set(paper.to_dict()) == set(ACTIVE_WHEN)


@pytest.mark.parametrize("key, value", [
    ("arena_radius_m", -1), ("robots", 0), ("robots", 2.5), ("detection", "sonar"),
    ("target_is_obstacle", "yes"), ("step_s", 0), ("trial_length_s", 1000.05),
    ("robots", 201),
])
def test_bad_values(key, value):
    with pytest.raises(ConfigError) as err:
        load_profile("paper", **{key: value})
    assert err.value.key in (key, "robots")
    message = str(err.value)
    assert key.split("_")[0] in message and "\n" not in message


def test_unknown_key_and_missing_file(tmp_path):
    with pytest.raises(ConfigError) as err:
        load_profile("paper", arena_radius=0.4)
    assert err.value.key == "arena_radius"
    with pytest.raises(ConfigError):
        load_profile(str(tmp_path / "nope.yaml"))
    bad = tmp_path / "bad.yaml"
    bad.write_text("robots: [1, 2\n")
    with pytest.raises(ConfigError):
        load_profile(str(bad))
    with pytest.raises(ConfigError):
        load_profile("gazebo")


# ---- every key does what it says --------------------------------------------------------------
# (profile, key, new value, other keys the new value needs); the run must come out different
CHANGES = [
    ("paper", "robots", 12, {}),
    ("paper", "trial_length_s", 90.0, {}),
    ("paper", "kilo_ticks_per_s", 31, {}),
    ("paper", "step_s", 0.0625, {}),
    ("argos", "segment_end", "exact", {}),
    ("paper", "arena_radius_m", 0.3, {}),
    ("paper", "wall_segments", 6, {}),
    ("paper", "body_radius_m", 0.02, {}),
    ("paper", "body_offset_m", 0.0, {}),
    ("paper", "wheel_base_m", 0.03, {}),
    ("paper", "straight_speed_m_per_s", 0.012, {}),
    ("paper", "turn_rate_deg_per_s", 60.0, {}),
    ("paper", "turn_duration", "argos_160", {"turn_kilo_ticks_per_pi": 160}),
    ("argos", "turn_kilo_ticks_per_pi", 100, {}),
    ("paper", "wheel_bias_mean_m_per_s", 0.001, {}),
    ("paper", "wheel_bias_sd_m_per_s", 0.001, {}),
    ("paper", "wheel_speed_factor_sd", 0.01, {}),
    ("paper", "target_is_obstacle", True, {"target_obstacle_radius_m": 0.021,
                                            "target_friction_coefficient": 0.25}),
    ("argos", "target_obstacle_radius_m", 0.04, {}),
    ("paper", "target_placement", "radius_uniform", {}),
    ("paper", "target_wall_margin_m", 0.2, {}),
    ("paper", "detection", "beacon", {"detection_noise_sd_m": 0.0, "beacon_period_kilo_ticks": 32}),
    ("paper", "detection_range_m", 0.1, {}),
    ("argos", "detection_noise_sd_m", 0.05, {}),
    ("argos", "beacon_period_kilo_ticks", 5, {}),
    ("paper", "start_placement", "argos_spacing", {"start_spacing_min_m": 0.08,
                                                    "start_spacing_max_m": 0.25}),
    ("argos", "start_spacing_min_m", 0.15, {}),
    ("argos", "start_spacing_max_m", 0.15, {}),
    ("paper", "lmcrw_step_scale_kilo_ticks", 400, {}),
    ("paper", "collision_iterations", 1, {}),
    ("paper", "robot_mass_kg", 0.02, {}),
    ("paper", "robot_moment_of_inertia_kg_m2", 1e-6, {}),
    ("paper", "servo_max_force_n", 0.0005, {}),
    ("paper", "servo_max_torque_n_m", 1e-5, {}),
    ("paper", "physics_substeps", 3, {}),
    ("argos", "target_friction_coefficient", 2.0, {}),
    ("argos", "wall_friction_coefficient", 0.0, {}),
    ("argos", "robot_friction_coefficient", 0.0, {}),
    ("argos", "compat", "original-code", {}),  # a BN controller's left turns
]


def outcome(cfg, key):
    """Everything a run reports: targets, final poses, first passage steps (3 trials)."""
    from kilobot_controllers.specs import rbn_spec

    spec = rbn_spec(20, 3) if key == "compat" else LMCRWSpec(0.75, 1.8)
    rec = simulate(cfg, spec, 1, 3)
    return rec.targets, rec.final_poses, rec.first_passage_steps


def differs(a, b):
    return any(x.shape != y.shape or not np.array_equal(x, y) for x, y in zip(a, b))


def test_every_key_is_covered_by_a_change_or_is_a_label():
    assert {key for _, key, _, _ in CHANGES} | {"profile"} == set(SCHEMA)


@pytest.mark.parametrize("profile, key, value, needs", CHANGES, ids=[c[1] for c in CHANGES])
def test_every_key_changes_the_run(profile, key, value, needs):
    # robots touch the target ring rarely (0.6% of robot-time in ARGoS): in 3 trials of 120 s
    # none does, in 600 s some do
    base = load_profile(profile, trial_length_s=600.0 if key == "target_friction_coefficient"
                        else 120.0)
    changed = base.replace(**{key: value, **needs})
    assert getattr(changed, key) == value
    assert differs(outcome(base, key), outcome(changed, key))


@pytest.mark.parametrize("key", sorted(ACTIVE_WHEN))
def test_a_key_is_refused_where_it_has_no_effect(key):
    mode, values = ACTIVE_WHEN[key]
    argos = load_profile("argos")
    with pytest.raises(ConfigError) as err:
        load_profile("paper", **{key: getattr(argos, key)})
    assert err.value.key == key and mode in str(err.value) and "no effect" in str(err.value)
    # switching the mode off drops the profile's own value of the key; naming it is refused
    off = {"turn_duration": "exact_angle", "target_is_obstacle": False, "detection": "proximity",
           "start_placement": "area_uniform"}[mode]
    assert getattr(argos.replace(**{mode: off}), key) is None
    with pytest.raises(ConfigError):
        argos.replace(**{mode: off, key: getattr(argos, key)})


def test_the_profile_key_is_the_unit_of_the_report(tmp_path, capsys):
    """`profile` names the model a run stands for: argos results are converted to the paper's
    unit (Kilobot ticks / 32), which is what evaluate prints; a 32-ticks/s paper profile's
    simulated seconds already are that unit."""
    import json
    import re

    from kilobot_sim.cli import main

    yaml_file = tmp_path / "mine.yaml"
    import yaml

    def printed_t_f():
        return float(re.search(r"^t_f = ([0-9.]+) s", capsys.readouterr().out, re.M).group(1))

    yaml_file.write_text(yaml.safe_dump({**load_profile("paper").to_dict(), "profile": "argos",
                                         "trial_length_s": 600.0}))
    assert main(["evaluate", "--profile", str(yaml_file), "--trials", "4", "--no-progress",
                 "--out", str(tmp_path / "run")]) == 0
    res = json.loads((tmp_path / "run" / "results.json").read_text())
    assert "fit_paper_s" in res and printed_t_f() == pytest.approx(res["fit_paper_s"]["t_f"], abs=0.5)
    yaml_file.write_text(yaml.safe_dump({**load_profile("paper").to_dict(), "trial_length_s": 600.0}))
    assert main(["evaluate", "--profile", str(yaml_file), "--trials", "4", "--no-progress",
                 "--out", str(tmp_path / "run2")]) == 0
    res = json.loads((tmp_path / "run2" / "results.json").read_text())
    assert "fit_paper_s" not in res and printed_t_f() == pytest.approx(res["fit_s"]["t_f"], abs=0.5)


# ---- the shared range checks (kilobot_controllers.base, re-exported here) --------------------
from kilobot_sim.config import SEED_MAX, check_int, check_number  # noqa: E402


@pytest.mark.parametrize("value", [0, 7, SEED_MAX, np.int64(5), np.uint8(3)])
def test_check_int_takes_integers_in_range_inclusive(value):
    got = check_int("seed", value, 0, SEED_MAX)
    assert got == value and type(got) is int


@pytest.mark.parametrize("value", [-1, SEED_MAX + 1, True, False, 2.0, "3", None, [1]])
def test_check_int_refuses_bools_floats_and_out_of_range(value):
    with pytest.raises(ConfigError) as err:
        check_int("seed", value, 0, SEED_MAX)
    assert str(err.value) == f"seed = {value!r} is not allowed: an integer from 0 to 2^63 - 1"


def test_check_int_with_one_bound_or_its_own_words():
    assert check_int("every", 10**30, 1) == 10**30
    with pytest.raises(ConfigError, match=r"^every = 0 is not allowed: an integer >= 1$"):
        check_int("every", 0, 1)
    with pytest.raises(ConfigError, match=r"^n = 3 is not allowed: an even number$"):
        check_int("n", 3, 0, 2, allowed="an even number")


@pytest.mark.parametrize("lo_open, hi_open, inside, outside", [
    (False, False, [0, 1, 0.5], [-1e-9, 1.000001]),
    (True, False, [1e-12, 1], [0, -0.0]),
    (False, True, [0, 0.999], [1, 1.0]),
])
def test_check_number_bounds(lo_open, hi_open, inside, outside):
    for v in inside:
        assert check_number("rho", v, 0, 1, lo_open, hi_open) == v
    for v in outside:
        with pytest.raises(ConfigError):
            check_number("rho", v, 0, 1, lo_open, hi_open)


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf"), 10**400, True,
                                   "0.5", None])
def test_check_number_refuses_non_finite_bools_and_text(value):
    with pytest.raises(ConfigError) as err:
        check_number("rho", value)  # no bounds: only a finite real number passes
    assert str(err.value).count("\n") == 0 and str(err.value).startswith("rho = ")


def test_check_number_says_the_range_in_one_line():
    with pytest.raises(ConfigError) as err:
        check_number("alpha", 2.5, 0, 2, lo_open=True)
    assert str(err.value) == "alpha = 2.5 is not allowed: a number > 0 and <= 2"
    with pytest.raises(ConfigError) as err:
        check_number("size", 0.5, 1, 20)
    assert str(err.value) == "size = 0.5 is not allowed: a number from 1 to 20"
    assert type(check_number("size", 3, 1, 20)) is float
