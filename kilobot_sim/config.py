"""World profiles: flat YAML files under config/, validated where they enter.

Every key carries its unit in its name. A bad key or value raises ConfigError, whose message is one
sentence naming the key, the value and what is allowed.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import os
import sys
from fractions import Fraction
from pathlib import Path
from typing import Any, Callable, Mapping

import yaml

from kilobot_controllers.base import (  # noqa: F401 - re-exported
    SEED_MAX, ConfigError, check_int, check_number, did_you_mean, range_text)

PROFILES = ("paper", "argos")
#: the setup behind the paper's numbers (the authors' ARGoS experiment): the default of every
#: command and node. `paper` is the model as the paper's text states it (docs/model.md).
DEFAULT_PROFILE = "argos"
#: what a profile other than the default is, said in one line when it is chosen
PROFILE_NOTES = {
    "paper": "profile paper: the model as the paper's text states it (32 ticks/s, exact turns, a "
             "target robots pass over); its t_f is in simulated seconds, about twice the paper's, "
             "whose numbers come from the setup of the default profile, argos",
}


def profile_note(name: str) -> str | None:
    """The one line that says what a non-default profile is (None for the default or a file)."""
    return PROFILE_NOTES.get(name)
PACKAGE_SHARE_NAME = "kilobot_swarm"


def _number(lo: float | None, hi: float | None, lo_open=False, hi_open=False, integer=False):
    """A number key's check (check_number's range; an integer key takes a whole float too, as
    YAML may write it) and its allowed values in words."""
    def check(value):
        try:
            v = check_number("", value, lo, hi, lo_open, hi_open)
        except ConfigError:
            return None
        if integer and not v.is_integer():
            return None
        return int(v) if integer else v

    return check, range_text(lo, hi, lo_open, hi_open, integer)


def _choice(*options):
    def check(value):
        return value if value in options else None

    return check, "one of " + ", ".join(options)


def _boolean():
    def check(value):
        return value if isinstance(value, bool) else None

    return check, "true or false"


def _key(check: tuple[Callable[[Any], Any], str], when: tuple[str, tuple] | None = None):
    """A WorldConfig field: its check (a function returning the clean value or None, and the
    allowed values in words) and, if it acts in one mode only, (the mode's key, its values)."""
    return dataclasses.field(metadata={"check": check, "when": when})


#: the paper's time unit: its t_f "s" are Kilobot ticks / PAPER_TICKS_PER_S
PAPER_TICKS_PER_S = 32

#: the most robots a world may hold (the world kernels lay per-robot state out in rows of this
#: fixed length)
MAX_ROBOTS = 200


def _acts(key: str, modes: Mapping[str, Any]) -> bool:
    if key not in ACTIVE_WHEN:
        return True
    mode, values = ACTIVE_WHEN[key]
    return modes.get(mode) in values


@dataclasses.dataclass(frozen=True)
class WorldConfig:
    """One validated profile. Field names are the YAML keys, each declared once here with its
    check (the allowed values, which SCHEMA lists) and, for a key that acts in one mode only, that
    mode (ACTIVE_WHEN); such a key is None where it has no effect."""

    profile: str = _key(_choice(*PROFILES))
    robots: int = _key(_number(1, MAX_ROBOTS, integer=True))
    trial_length_s: float = _key(_number(0, 1e6, lo_open=True))
    kilo_ticks_per_s: int = _key(_number(0, 1000, lo_open=True, integer=True))
    step_s: float = _key(_number(0, 10, lo_open=True))
    segment_end: str = _key(_choice("exact", "after"))
    arena_radius_m: float = _key(_number(0.05, 100))
    wall_segments: int = _key(_number(0, 10000, integer=True))
    body_radius_m: float = _key(_number(0.001, 1))
    body_offset_m: float = _key(_number(0, 1))
    wheel_base_m: float = _key(_number(0.001, 1))
    straight_speed_m_per_s: float = _key(_number(0, 1, lo_open=True))
    turn_rate_deg_per_s: float = _key(_number(0, 3600, lo_open=True))
    turn_duration: str = _key(_choice("exact_angle", "argos_160"))
    turn_kilo_ticks_per_pi: float | None = _key(
        _number(0, 1e5, lo_open=True), when=("turn_duration", ("argos_160",)))
    wheel_bias_mean_m_per_s: float = _key(_number(-1, 1))
    wheel_bias_sd_m_per_s: float = _key(_number(0, 1))
    wheel_speed_factor_sd: float = _key(_number(0, 1))
    target_is_obstacle: bool = _key(_boolean())
    target_obstacle_radius_m: float | None = _key(
        _number(0, 10), when=("target_is_obstacle", (True,)))
    target_placement: str = _key(_choice("area_uniform", "radius_uniform"))
    target_wall_margin_m: float = _key(_number(0, 10))
    detection: str = _key(_choice("proximity", "beacon"))
    detection_range_m: float = _key(_number(0, 10, lo_open=True))
    detection_noise_sd_m: float | None = _key(_number(0, 10), when=("detection", ("beacon",)))
    beacon_period_kilo_ticks: int | None = _key(
        _number(1, 1e6, integer=True), when=("detection", ("beacon",)))
    start_placement: str = _key(_choice("area_uniform", "argos_spacing"))
    start_spacing_min_m: float | None = _key(
        _number(0, 10), when=("start_placement", ("argos_spacing",)))
    start_spacing_max_m: float | None = _key(
        _number(0, 10), when=("start_placement", ("argos_spacing",)))
    lmcrw_step_scale_kilo_ticks: float = _key(_number(0, 1e6, lo_open=True))
    robot_mass_kg: float = _key(_number(0, 100, lo_open=True))
    robot_moment_of_inertia_kg_m2: float = _key(_number(0, 100, lo_open=True))
    servo_max_force_n: float = _key(_number(0, 1000, lo_open=True))
    servo_max_torque_n_m: float = _key(_number(0, 1000, lo_open=True))
    physics_substeps: int = _key(_number(1, 1000, integer=True))
    collision_iterations: int = _key(_number(1, 100, integer=True))
    wall_friction_coefficient: float = _key(_number(0, 100))
    robot_friction_coefficient: float = _key(_number(0, 100))
    target_friction_coefficient: float | None = _key(
        _number(0, 100), when=("target_is_obstacle", (True,)))
    compat: str = _key(_choice("none", "original-code"))

    # ---- derived quantities -------------------------------------------------------------------
    @property
    def kilo_ticks_per_step(self) -> Fraction:
        """Exact kilo-ticks per step (1 in `paper`, 31/10 in `argos`)."""
        return Fraction(self.kilo_ticks_per_s) * Fraction(str(self.step_s))

    @property
    def n_steps(self) -> int:
        return int(round(self.trial_length_s / self.step_s))

    @property
    def paper_s_per_s(self) -> float:
        """The paper's seconds (Kilobot ticks / 32) in one simulated second."""
        return self.kilo_ticks_per_s / PAPER_TICKS_PER_S

    @property
    def turn_rate_rad_per_s(self) -> float:
        return math.radians(self.turn_rate_deg_per_s)

    def kilo_ticks_at(self, step: int) -> int:
        """Kilo-tick counter after `step` steps (fraction carried)."""
        num, den = self._kilo_ticks_ratio
        return (step * num) // den

    @functools.cached_property
    def _kilo_ticks_ratio(self) -> tuple[int, int]:
        f = self.kilo_ticks_per_step
        return f.numerator, f.denominator

    def to_dict(self) -> dict[str, Any]:
        """The keys that act in this profile (those that have no effect are left out)."""
        d = dataclasses.asdict(self)
        return {k: v for k, v in d.items() if _acts(k, d)}

    def replace(self, **overrides: Any) -> "WorldConfig":
        """This profile with some keys changed. A key inherited from it that the new modes
        leave without effect is dropped; one given here where it has no effect is refused."""
        raw = {**self.to_dict(), **overrides}
        for key in ACTIVE_WHEN:
            if key in raw and key not in overrides and not _acts(key, raw):
                del raw[key]
        return validate_config(raw, source="override")


#: every key's check, in the dataclass's order: key -> (check, the allowed values in words)
SCHEMA: dict[str, tuple[Callable[[Any], Any], str]] = {
    f.name: f.metadata["check"] for f in dataclasses.fields(WorldConfig)}
#: keys that act in one mode only: key -> (the mode's key, the values under which it acts).
#: Elsewhere such a key is refused, and it is None in the WorldConfig.
ACTIVE_WHEN: dict[str, tuple[str, tuple]] = {
    f.name: f.metadata["when"] for f in dataclasses.fields(WorldConfig) if f.metadata["when"]}


def validate_config(raw: Mapping[str, Any], source: str = "config") -> WorldConfig:
    if not isinstance(raw, Mapping):
        raise ConfigError(source, type(raw).__name__, "a mapping of key: value")
    where = "" if source == "config" else f" (in {source})"  # a profile file names itself
    unknown = sorted(set(raw) - set(SCHEMA))
    if unknown:
        raise ConfigError(unknown[0], raw[unknown[0]], f"not a known key{where}"
                          + did_you_mean(unknown[0], SCHEMA) + "; known keys are "
                          + ", ".join(SCHEMA))
    modes = {mode for mode, _ in ACTIVE_WHEN.values()}
    clean = {}
    for key in sorted(SCHEMA, key=lambda k: k not in modes):  # the modes first
        check, text = SCHEMA[key]
        if not _acts(key, clean):
            mode, values = ACTIVE_WHEN[key]
            if raw.get(key) is not None:
                raise ConfigError(key, raw[key], f"no effect while {mode} is {clean[mode]!r} "
                                  f"(it acts only with {mode}: {', '.join(map(str, values))}); "
                                  "leave it out")
            clean[key] = None
            continue
        if key not in raw:
            needs = f" when {ACTIVE_WHEN[key][0]} is {clean[ACTIVE_WHEN[key][0]]!r}" \
                if key in ACTIVE_WHEN else ""
            raise ConfigError(key, None, f"the key is required{needs}, and missing{where}")
        value = check(raw[key])
        if value is None:
            raise ConfigError(key, raw[key], text + where)
        clean[key] = value
    cfg = WorldConfig(**clean)
    _check_consistency(cfg)
    return cfg


def _check_consistency(cfg: WorldConfig) -> None:
    if 0 < cfg.wall_segments < 3:
        raise ConfigError("wall_segments", cfg.wall_segments,
                          "0 (a circular wall) or a polygon of at least 3 faces")
    if cfg.body_radius_m * 4 >= cfg.arena_radius_m:
        raise ConfigError("arena_radius_m", cfg.arena_radius_m,
                          f"more than 4 body radii ({4 * cfg.body_radius_m:g} m)")
    if cfg.start_spacing_max_m is not None and cfg.start_spacing_max_m < cfg.start_spacing_min_m:
        raise ConfigError("start_spacing_max_m", cfg.start_spacing_max_m,
                          f">= start_spacing_min_m ({cfg.start_spacing_min_m:g})")
    if cfg.target_wall_margin_m >= cfg.arena_radius_m:
        raise ConfigError("target_wall_margin_m", cfg.target_wall_margin_m,
                          f"< arena_radius_m ({cfg.arena_radius_m:g})")
    f = cfg.kilo_ticks_per_step
    if f.denominator > 1000 or f < Fraction(1, 1000):
        raise ConfigError("step_s", cfg.step_s,
                          "a step of at least 1/1000 Kilobot tick given as a short decimal")
    steps = cfg.trial_length_s / cfg.step_s
    if abs(steps - round(steps)) > 1e-6 or steps < 1:
        raise ConfigError("trial_length_s", cfg.trial_length_s,
                          f"a positive whole number of steps of step_s = {cfg.step_s:g} s")
    if 2 * cfg.robots * (cfg.body_radius_m * 1.2) ** 2 > (cfg.arena_radius_m - cfg.body_radius_m) ** 2:
        raise ConfigError("robots", cfg.robots, "few enough to fit in the arena without overlap")


def config_dirs() -> list[Path]:
    """Where profile YAML files are looked up: the source tree, then the installed share dir."""
    module = Path(__file__).resolve()
    dirs = [module.parent.parent / "config"]  # a source checkout or an editable install
    # an installed prefix: <prefix>/lib/pythonX.Y/site-packages/kilobot_sim/config.py
    if len(module.parents) > 4:
        dirs.append(module.parents[4] / "share" / PACKAGE_SHARE_NAME / "config")
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) + [sys.prefix]:
        if prefix:
            dirs.append(Path(prefix) / "share" / PACKAGE_SHARE_NAME / "config")
    return [d for d in dirs if d.is_dir()]


def read_yaml(path: Path, key: str = "config file") -> Any:
    if not path.is_file():
        raise ConfigError(key, str(path), "an existing readable file")
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        first = str(exc).splitlines()[0] if str(exc) else "syntax error"
        raise ConfigError(key, str(path), f"valid YAML ({first})") from None
    except UnicodeDecodeError:
        raise ConfigError(key, str(path), "a UTF-8 text file of YAML") from None
    except OSError as exc:
        raise ConfigError(key, str(path), f"a readable file ({exc.strerror})") from None


def load_profile(name_or_path: str = DEFAULT_PROFILE, **overrides: Any) -> WorldConfig:
    """Load a shipped profile by name (`paper`, `argos`) or a YAML file by path."""
    if name_or_path in PROFILES:  # parsed once per process
        base = _shipped_profile(name_or_path)
        return base.replace(**overrides) if overrides else base
    return _load_profile(name_or_path, **overrides)


@functools.lru_cache(maxsize=8)
def _shipped_profile(name: str) -> WorldConfig:
    return _load_profile(name)


def _load_profile(name_or_path: str, **overrides: Any) -> WorldConfig:
    if name_or_path in PROFILES:
        for d in config_dirs():
            path = d / f"{name_or_path}.yaml"
            if path.is_file():
                break
        else:
            raise ConfigError("profile", name_or_path, "a profile whose YAML file is installed")
    elif name_or_path.endswith((".yaml", ".yml")):
        path = Path(name_or_path)
    else:
        raise ConfigError("profile", name_or_path, "paper, argos or a path to a .yaml file")
    raw = read_yaml(path, key="profile")
    if not isinstance(raw, Mapping):
        raise ConfigError("profile", str(path), "a YAML mapping of key: value")
    cfg = validate_config(dict(raw), source=str(path))
    return cfg.replace(**overrides) if overrides else cfg


def parse_overrides(items: list[str], option: str = "--set") -> dict:
    """`KEY=VALUE` items (of --set, or `option`) as a dict, each value read as YAML."""
    out = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(option, item, "KEY=VALUE, e.g. trial_length_s=600")
        key, value = item.split("=", 1)
        if key.strip() == "profile":  # it names the file the values came from, changes none
            raise ConfigError("profile", value, "a profile chosen with --profile, not with "
                              "KEY=VALUE")
        try:
            out[key.strip()] = yaml.safe_load(value)
        except yaml.YAMLError:
            raise ConfigError(key.strip(), value, "a YAML scalar") from None
    return out
