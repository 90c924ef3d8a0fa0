"""Controller specifications, their registry, and the one-robot controller used by ROS nodes."""
from __future__ import annotations

import dataclasses
from typing import ClassVar

import numpy as np

from kilobot_controllers import kernels as K
from kilobot_controllers.boolean_network import BooleanNetwork
from kilobot_controllers.base import SEED_MAX, ConfigError, check_int, check_number



def timing_vector(cfg) -> np.ndarray:
    """The profile's controller timing: segment rule, turn-duration rule, LMCRW step scale."""
    ct = np.zeros(K.CT_SIZE)
    ct[K.CT_SEGMENT_AFTER] = cfg.segment_end == "after"
    ct[K.CT_TURN_ARGOS] = cfg.turn_duration == "argos_160"
    ct[K.CT_TURN_KT_PER_RAD] = cfg.kilo_ticks_per_s / cfg.turn_rate_rad_per_s
    ct[K.CT_TURN_KT_PER_PI] = cfg.turn_kilo_ticks_per_pi or 0.0
    ct[K.CT_STEP_SCALE] = cfg.lmcrw_step_scale_kilo_ticks
    ct[K.CT_LEFT_INT_ABS] = cfg.compat == "original-code"
    return ct


#: network arrays for controllers without a network (and for advance() with external modes)
NO_NETWORK = (np.zeros((1, 1), np.int32), np.zeros((1, 1), np.uint8), np.zeros(1, np.int32),
               np.zeros((1, 1), np.int8), False)


@dataclasses.dataclass(frozen=True)
class LMCRWSpec:
    """Levy-modulated correlated random walk with turn concentration rho and stability alpha."""

    rho: float
    alpha: float
    name: ClassVar[str] = "lmcrw"
    kind: ClassVar[int] = K.KIND_LMCRW

    def __post_init__(self):
        object.__setattr__(self, "rho", check_number("rho", self.rho, 0, 1, hi_open=True))
        object.__setattr__(self, "alpha", check_number("alpha", self.alpha, 0, 2, lo_open=True))

    n_nodes = 0
    initial_states = None

    def params(self) -> np.ndarray:
        return np.array([self.rho, self.alpha])

    def network_arrays(self):
        return NO_NETWORK

    def describe(self) -> dict:
        return {"controller": self.name, "rho": self.rho, "alpha": self.alpha}


@dataclasses.dataclass(frozen=True)
class BNSpec:
    """A Boolean network shared by all robots; each robot starts from its own random state."""

    network: BooleanNetwork
    source: str = "file"
    name: ClassVar[str] = "bn"
    kind: ClassVar[int] = K.KIND_BN

    @property
    def n_nodes(self) -> int:
        return self.network.n_nodes

    def params(self) -> np.ndarray:
        return np.zeros(2)

    def network_arrays(self):
        return self.network.compiled()

    @property
    def initial_states(self):
        """(robots, N) fixed initial states the network file carries, or None."""
        return self.network.initial_states

    def describe(self) -> dict:
        return {"controller": self.name, "source": self.source, **self.network.to_dict()}


def rbn_spec(n_nodes: int, seed: int, left_fold: bool = False) -> BNSpec:
    return BNSpec(BooleanNetwork.random(n_nodes, seed, left_fold), source=f"rbn(N={n_nodes}, seed={seed})")


def network_file_spec(path, fold: str | None = None) -> BNSpec:
    """A network file as a spec. The file's reduction holds unless fold ("pairwise" or "left")
    is given; one rule for the command line and the nodes, so one file is one network."""
    if fold not in (None, "", "pairwise", "left"):
        raise ConfigError("fold", fold, "pairwise or left (or unset: the file's own reduction)")
    return BNSpec(BooleanNetwork.load(path, None if not fold else fold == "left"), source=str(path))


def spec_from_dict(controller) -> "LMCRWSpec | BNSpec":
    """A spec from its JSON form: {"name": "lmcrw", "rho", "alpha"} | {"name": "bn", "genome",
    "fold", "decoding" (row-major, or hankel for compat original-code)} | {"name": "rbn", "nodes", "network_seed", "fold"}; ConfigError names a bad field."""
    if not isinstance(controller, dict):
        raise ConfigError("controller", controller, "an object with a name (lmcrw, bn, rbn)")
    name = controller.get("name")
    fold = controller.get("fold", "pairwise")
    if fold not in ("pairwise", "left"):
        raise ConfigError("fold", fold, "pairwise or left")
    if name == "lmcrw":
        return LMCRWSpec(controller.get("rho"), controller.get("alpha"))
    if name == "bn":
        genome = controller.get("genome")
        if not isinstance(genome, list) or not all(
                isinstance(g, (int, np.integer)) and not isinstance(g, bool) for g in genome):
            raise ConfigError("genome", "not a list of integers", "a list of integers 0, 1 or 2")
        decoding = controller.get("decoding", "row-major")
        if decoding not in ("row-major", "hankel"):
            raise ConfigError("decoding", decoding, "row-major, or hankel (the authors' defect, "
                                                    "on purpose only)")
        return BNSpec(BooleanNetwork.from_genome(np.array(genome, np.int64), fold == "left",
                                                 hankel=decoding == "hankel"),
                      source="genome" if decoding == "row-major" else "genome (hankel decoding)")
    if name == "rbn":
        seed = check_int("network_seed", controller.get("network_seed", 0), 0, SEED_MAX)
        return rbn_spec(controller.get("nodes"), seed, fold == "left")
    raise ConfigError("controller.name", name, "lmcrw, bn or rbn")


def initial_bn_state(n_nodes: int, seed: int, evaluation: int, trial: int, robot: int) -> np.ndarray:
    """The robot's initial network state, as the batch engine draws it."""
    out = np.zeros(n_nodes, np.uint8)
    K.bn_init_state(out, seed, evaluation, trial, robot)
    return out


def controllers(spec, cfg, seed: int, evaluation: int, trial: int,
                initial_states: np.ndarray | None = None, first_robot: int = 0,
                n: int | None = None) -> K.Controllers:
    """The Controllers bundle of robots first_robot .. first_robot + n - 1 (all of the
    profile's robots by default) in one trial, as the batch engine builds it: a robot's network
    starts in initial_states[robot] if given, else in the network file's fixed state
    (spec.initial_states) if it has one, else in the state its own stream draws."""
    n = cfg.robots - first_robot if n is None else n
    states = initial_states if initial_states is not None else spec.initial_states
    inputs, neg, k, gates, left_fold = spec.network_arrays()
    use = states is not None and spec.n_nodes > 0
    if use:
        states = np.asarray(states, np.uint8)
        if states.ndim != 2 or states.shape[0] < first_robot + n or states.shape[1] < spec.n_nodes:
            raise ConfigError("initial_states", f"shape {states.shape}",
                              f"one row of {spec.n_nodes} states per robot "
                              f"({first_robot + n} rows)")
    else:
        states = np.zeros((1, 1), np.uint8)
    return K.new_controllers(spec.kind, spec.params(), timing_vector(cfg), inputs, neg, k, gates,
                             bool(left_fold), spec.n_nodes, states, use, seed, evaluation, trial,
                             first_robot, n)


class RobotController:
    """One robot's controller on the shared kernels: `mode_at(step)` gives its motor mode.

    This is what a per-robot ROS node runs. Steps must be asked in order 0, 1, 2, ...
    """

    def __init__(self, spec, cfg, seed: int, evaluation: int, trial: int, robot: int,
                 initial_state: np.ndarray | None = None):
        self.spec, self.cfg, self.robot = spec, cfg, robot
        states = None
        if initial_state is not None:
            states = np.zeros((robot + 1, len(initial_state)), np.uint8)
            states[robot] = initial_state
        self.ctl = controllers(spec, cfg, seed, evaluation, trial, states, robot, 1)
        self.next_step = 0
        self.mode = K.STOP

    def mode_at(self, step: int) -> int:
        if step != self.next_step:
            raise ValueError(f"expected step {self.next_step}, got {step}")
        self.next_step += 1
        kt = self.cfg.kilo_ticks_at(step)
        if kt < self.ctl.cs[0, K.CS_DUE]:
            return self.mode  # mid-segment: the kernel would return the same mode
        self.mode = int(K.controller_tick(0, kt, *self.ctl))
        return self.mode

