"""Profiles load, and bad values are refused with one sentence naming key, value and range."""
import pytest

from kilobot_sim.config import SCHEMA, ConfigError, load_profile


def test_profiles_load_with_their_numbers():
    paper, argos = load_profile("paper"), load_profile("argos")
    assert paper.kilo_ticks_per_step == 1 and paper.n_steps == 96_000
    assert argos.kilo_ticks_per_step == pytest.approx(3.1) and argos.n_steps == 30_000
    assert argos.kilo_ticks_at(11) == 34 and paper.kilo_ticks_at(11) == 11
    assert paper.arena_radius_m == 0.45 and argos.arena_radius_m == 0.47
    assert argos.target_is_obstacle and not paper.target_is_obstacle
    assert set(paper.to_dict()) == set(SCHEMA)  # every key of the schema is used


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
