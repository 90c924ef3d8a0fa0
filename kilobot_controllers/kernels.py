"""numba kernels of the controllers: decision rules and the per-robot motion-segment clock.

These functions are the controllers. The batch engine inlines them in its parallel loop and the
per-robot ROS node calls them on a one-robot slice, so both run the same code on the same streams.

A controller is a decision rule: at each decision point it returns a signed turn angle (radians,
negative = left, i.e. anticlockwise) and a straight duration in kilo-ticks. `decide` dispatches on
the controller kind; a new controller (closed-loop ones included) adds a kind there.

The segment clock turns decisions into one motor mode per step: turn, then straight, then decide
again. Array layouts (robot axis first):
  cs[r]   int64[CS_SIZE]  phase, kilo-tick when the phase is due to end, turn mode, straight kilo-ticks,
                          and three tallies the clock keeps for D-bar: decisions taken, straight
                          kilo-ticks decided, straight kilo-ticks executed (finished segments)
  crng[r] uint64          the robot's controller stream
  bn_state[r, :N] uint8   the robot's Boolean-network state (unused by LMCRW)
"""
from collections import namedtuple

import numpy as np

from kilobot_controllers.base import kernel
from kilobot_controllers.rng import (
    STREAM_BN_INIT,
    STREAM_CONTROLLER,
    exponential,
    next_u64,
    stream_seed,
    uniform,
    uniform_open,
)

# motor modes (what cmd_vel carries)
STOP, STRAIGHT, LEFT, RIGHT = 0, 1, 2, 3

# controller kinds
KIND_LMCRW, KIND_BN = 0, 1

# segment phases
PHASE_DECIDE, PHASE_TURN, PHASE_STRAIGHT = 0, 1, 2
(CS_PHASE, CS_DUE, CS_TURN_MODE, CS_STRAIGHT_KT, CS_DECISIONS, CS_DECIDED_KT, CS_EXECUTED_KT,
 CS_SIZE) = range(8)

# controller timing vector `ct` (profile-dependent, see timing_vector)
(CT_SEGMENT_AFTER, CT_TURN_ARGOS, CT_TURN_KT_PER_RAD, CT_TURN_KT_PER_PI, CT_STEP_SCALE,
 CT_LEFT_INT_ABS, CT_SIZE) = range(7)
# LMCRW parameter vector `cf`
CF_RHO, CF_ALPHA = 0, 1

# Gates of the Boolean network
GATE_AND, GATE_OR, GATE_XOR = 0, 1, 2

#: a straight segment longer than any trial; |X|*c beyond it is clipped only to stay in int64
MAX_STRAIGHT_KT = 1 << 40


@kernel()
def wrapped_cauchy_abs(rho, u):
    """|theta| for the wrapped Cauchy with concentration rho, folded to [0, pi]."""
    return abs(2.0 * np.arctan(((1.0 - rho) / (1.0 + rho)) * np.tan(np.pi * (u - 0.5))))


@kernel()
def symmetric_stable(alpha, v, w):
    """Chambers-Mallows-Stuck: symmetric alpha-stable, unit scale, from V~U(-pi/2, pi/2), W~Exp(1)."""
    if alpha == 1.0:
        return np.tan(v)
    return (np.sin(alpha * v) / np.cos(v) ** (1.0 / alpha)
            * (np.cos(v - alpha * v) / w) ** ((1.0 - alpha) / alpha))


@kernel(borrows=True)
def lmcrw_decide(cf, ct, crng, r):
    """One LMCRW decision: side, |theta| (wrapped Cauchy), then straight |X| * c (alpha-stable)."""
    left = uniform(crng, r) < 0.5
    theta = wrapped_cauchy_abs(cf[CF_RHO], uniform_open(crng, r))
    v = np.pi * (uniform_open(crng, r) - 0.5)
    w = exponential(crng, r)
    x = abs(symmetric_stable(cf[CF_ALPHA], v, w)) * ct[CT_STEP_SCALE]
    straight = MAX_STRAIGHT_KT if not (x < MAX_STRAIGHT_KT) else np.int64(x)
    return (-theta if left else theta), straight


@kernel()
def gate(g, a, b):
    if g == GATE_AND:
        return a & b
    if g == GATE_OR:
        return a | b
    return a ^ b


@kernel(borrows=True)
def bn_step(state, out, inputs, neg, k, gates, left_fold, scratch):
    """One synchronous update of all nodes from `state` into `out`.

    inputs[i, :k[i]] are node i's input indices (ascending j), neg[i, m] marks a negated input.
    Pairwise reduction: list = inputs; for m = 0..K-2 append G[i][m](list[2m], list[2m+1]);
    the new state is the last element. left_fold uses ((a o b) o c) o d instead.
    Nodes with K <= 1 keep their state.
    """
    n = state.shape[0]
    for i in range(n):
        ki = k[i]
        if ki <= 1:
            out[i] = state[i]
            continue
        for m in range(ki):
            scratch[m] = state[inputs[i, m]] ^ neg[i, m]
        if left_fold:
            acc = scratch[0]
            for m in range(ki - 1):
                acc = gate(gates[i, m], acc, scratch[m + 1])
            out[i] = acc
        else:
            for m in range(ki - 1):
                scratch[ki + m] = gate(gates[i, m], scratch[2 * m], scratch[2 * m + 1])
            out[i] = scratch[2 * ki - 2]


@kernel()
def bn_decode(state):
    """(signed turn angle, straight kilo-ticks) encoded by a state; negative angle = left."""
    n = state.shape[0] // 2
    a = 0
    d = 0
    for i in range(n):
        a += np.int64(state[i]) << i
        d += np.int64(state[n + i]) << i
    half = (np.int64(1) << (n - 1)) - 1
    theta = np.pi * (a - half) / max(half, 1)
    return theta, d


@kernel(borrows=True)
def bn_decide(state, nxt, inputs, neg, k, gates, left_fold, scratch):
    """Decode the current state, then step the network once (in place)."""
    theta, straight = bn_decode(state)
    bn_step(state, nxt, inputs, neg, k, gates, left_fold, scratch)
    for i in range(state.shape[0]):  # a slice assignment would allocate (borrows=True)
        state[i] = nxt[i]
    return theta, straight


@kernel()
def turn_kilo_ticks(theta_abs, ct):
    if ct[CT_TURN_ARGOS] != 0.0:
        return np.int64(theta_abs / np.pi * ct[CT_TURN_KT_PER_PI])
    return np.int64(theta_abs * ct[CT_TURN_KT_PER_RAD] + 0.5)


@kernel(borrows=True)
def decide(r, kind, cf, ct, crng, bn_state, bn_next, inputs, neg, k, gates, left_fold, scratch):
    if kind == KIND_LMCRW:
        return lmcrw_decide(cf, ct, crng, r)
    return bn_decide(bn_state[r], bn_next, inputs, neg, k, gates, left_fold, scratch)


@kernel(borrows=True)
def controller_tick(r, kt, kind, cf, ct, cs, crng, bn_state, bn_next, inputs, neg, k, gates,
                    left_fold, scratch):
    """Motor mode of robot r for the step that starts at kilo-tick `kt`.

    A D-kilo-tick phase that starts at kilo-tick t0 ends at the first step whose kilo-tick is
    >= t0 + D (`exact`) or > t0 + D (`after`, the ARGoS check). cs[r, CS_DUE] is that kilo-tick,
    so until then the mode cannot change and a caller may skip the call (the batch engine does).
    At most one decision per step: a decision whose turn and straight parts are both empty leaves
    the robot stopped for that step.
    """
    after = np.int64(ct[CT_SEGMENT_AFTER] != 0.0)
    decided = False
    while True:
        phase = cs[r, CS_PHASE]
        if phase == PHASE_TURN:
            if kt < cs[r, CS_DUE]:
                return cs[r, CS_TURN_MODE]
            cs[r, CS_PHASE] = PHASE_STRAIGHT
            cs[r, CS_DUE] = kt + cs[r, CS_STRAIGHT_KT] + after
        elif phase == PHASE_STRAIGHT:
            if kt < cs[r, CS_DUE]:
                return STRAIGHT
            # the segment began at CS_DUE - CS_STRAIGHT_KT - after and ends now
            cs[r, CS_EXECUTED_KT] += kt - (cs[r, CS_DUE] - cs[r, CS_STRAIGHT_KT] - after)
            cs[r, CS_PHASE] = PHASE_DECIDE
        else:
            if decided:
                cs[r, CS_DUE] = kt + 1
                return STOP
            theta, straight = decide(r, kind, cf, ct, crng, bn_state, bn_next, inputs, neg, k,
                                     gates, left_fold, scratch)
            decided = True
            cs[r, CS_DECISIONS] += 1
            cs[r, CS_DECIDED_KT] += straight
            cs[r, CS_TURN_MODE] = LEFT if theta < 0.0 else RIGHT
            if theta < 0.0 and kind == KIND_BN and ct[CT_LEFT_INT_ABS] != 0.0:
                # the authors' BN controller took C's integer abs() of the left angle as a
                # fraction of pi: 0 (a zero-length turn) unless it is the extreme code, -pi
                theta = -np.pi * np.floor(-theta / np.pi + 1e-9)
            cs[r, CS_STRAIGHT_KT] = straight
            cs[r, CS_PHASE] = PHASE_TURN
            cs[r, CS_DUE] = kt + turn_kilo_ticks(abs(theta), ct) + after

@kernel()
def bn_init_state(row, seed, evaluation, trial, robot):
    """A robot's initial network state: bit i of successive words of its BN-init stream."""
    st = np.empty(1, np.uint64)
    st[0] = stream_seed(seed, evaluation, trial, robot, STREAM_BN_INIT)
    word = np.uint64(0)
    for i in range(row.shape[0]):
        if i % 64 == 0:
            word = next_u64(st, 0)
        row[i] = np.uint8((word >> np.uint64(i % 64)) & np.uint64(1))


#: one trial's controllers, as advance() takes them: kind and parameters (cf), the profile's
#: timing (ct), per robot its segment state (cs) and random stream (crng), the networks' states
#: (bn_state) and work rows (bn_next, scratch), and the network arrays (inputs, neg, k, gates,
#: left_fold; placeholders without a network)
Controllers = namedtuple("Controllers", ["kind", "cf", "ct", "cs", "crng", "bn_state", "bn_next",
                                         "inputs", "neg", "k", "gates", "left_fold", "scratch"])


@kernel()
def new_controllers(kind, cf, ct, inputs, neg, k, gates, left_fold, n_nodes, init_states,
                    use_init, seed, evaluation, trial, first_robot, n):
    """Controllers of robots first_robot .. first_robot + n - 1 of a trial: each robot's stream
    keyed by (seed, evaluation, trial, robot); its network state init_states[r] where use_init
    (a network file's fixed states, row r of the trial's robots), else drawn from its own
    BN-init stream. The one builder of the batch engine, `trajectories` and RobotController."""
    cs = np.zeros((n, CS_SIZE), np.int64)
    crng = np.empty(n, np.uint64)
    nn = max(n_nodes, 1)
    bn_state = np.zeros((n, nn), np.uint8)
    for r in range(n):
        robot = first_robot + r
        crng[r] = stream_seed(seed, evaluation, trial, robot, STREAM_CONTROLLER)
        if n_nodes > 0:
            if use_init:
                bn_state[r, :] = init_states[robot, :n_nodes]
            else:
                bn_init_state(bn_state[r], seed, evaluation, trial, robot)
    return Controllers(kind, cf, ct, cs, crng, bn_state, np.zeros(nn, np.uint8), inputs, neg, k,
                       gates, left_fold, np.zeros(2 * nn, np.uint8))


@kernel()
def segment_tallies(cs, ct, kt_end, out):
    """Sum the clock's tallies over robots into out[3] at kilo-tick kt_end (the trial's end):
    decisions, straight kilo-ticks decided, straight kilo-ticks executed. A straight segment still
    running at kt_end counts the part executed so far."""
    after = np.int64(ct[CT_SEGMENT_AFTER] != 0.0)
    out[:] = 0
    for r in range(cs.shape[0]):
        out[0] += cs[r, CS_DECISIONS]
        out[1] += cs[r, CS_DECIDED_KT]
        out[2] += cs[r, CS_EXECUTED_KT]
        if cs[r, CS_PHASE] == PHASE_STRAIGHT:
            start = cs[r, CS_DUE] - cs[r, CS_STRAIGHT_KT] - after
            out[2] += max(kt_end - start, np.int64(0))
