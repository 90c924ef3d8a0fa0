"""The evaluate protocol's texts: versioned JSON goals and replies, checked, with ids. Imports
no ROS (the protocol's state machines, kilobot_sim.nodes.protocol, are tested without DDS).

They are the worker's internal form, never on the wire: a worker's one interface is the Evaluate
action (msg_tools.contract, kilobot_sim.nodes.evaluate_action), whose goal becomes a goal text
here (contract.evaluate_goal_text) and whose feedback and result are made of the replies. Each
text carries the client-chosen `id` (the goal's request_id), and every reply the sha256 of the
goal's text, which the client checks.

Goal (schema kilobot-evaluate-request/2, op "evaluate"):
  {"schema": "kilobot-evaluate-request/2", "op": "evaluate", "id": "client-chosen, unique",
   "controller": {"name": "lmcrw", "rho": 0.75, "alpha": 1.8}
               | {"name": "bn", "genome": [0, 1, 2, ...], "fold": "pairwise"}
               | {"name": "rbn", "nodes": 20, "network_seed": 3},
   "profile": "argos" (the default) | "paper", "overrides": {"trial_length_s": 600},
   "seed": 1, "evaluation": 0, "trials": 100  (or "trial_indices": [0, 5, 9]),
   "initial_states": [[0, 1, ...], ...]  (optional, robots x nodes)}
Cancel: {"schema": "kilobot-evaluate-request/2", "op": "cancel", "id": "the goal's id"}

Reply (schema kilobot-evaluate-reply/1), one of these statuses for an id:
  accepted   {"queued": n}  the goal is queued (n goals ahead of it) or running
  busy       {"reason"}     the worker's queue is full: send it again later or elsewhere
  refused    {"reason"}     the goal is invalid or over the cost bound (one line, names the field)
  progress   {"trials_done", "trials"}  after each chunk of trials
  done       {"trials": [...], "first_passage_steps": [[...]], "step_s", "n_steps",
              "segments": [[decisions, straight kilo-ticks decided, turns], ...] (per trial),
              "fit": {"t_f", "lambda", "k", ...}, "engine_s", "engine_cpu_s", "threads"}
              (everything a unit run in the client's own process stores, so a unit reads
              the same whoever ran it)
  cancelled  {"trials_done"}
  failed     {"reason"}     the run raised (the worker carries on)
A goal re-sent with an id the worker already holds is not run twice: the worker answers with
its current status (or the stored final reply). Every reply carries the message's "id" and its
"request_sha256" whenever they can be read (a refusal of an unreadable or old-schema message
too). Keys a goal does not know (a misspelt "overides") are refused by name.

Cost bound: trials x steps x robots (robot-ticks) of a goal must not exceed the worker's
`max_request_robot_ticks` (default MAX_REQUEST_ROBOT_TICKS, ten paper-scale evaluations).
Size bound: a goal whose `done` reply could be longer than MAX_REPLY_CHARS (trials x robots
first passage steps, and the tallies) is refused before it runs; split it. A worker keeps its
final replies (to answer a re-sent goal) up to MAX_KEPT_REPLY_CHARS in all, oldest dropped first.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json

import numpy as np

from kilobot_controllers.base import SEED_MAX, check_int

SCHEMA_EVALUATE_REQUEST = "kilobot-evaluate-request/2"
SCHEMA_EVALUATE_REPLY = "kilobot-evaluate-reply/1"

#: the largest batch one goal may ask for in trials (a paper-scale GA generation is 40 x 8)
MAX_REQUEST_TRIALS = 100_000
#: the default cost bound of one goal in robot-ticks: 10 paper evaluations (100 trials x 20
#: robots x 96 000 steps each)
MAX_REQUEST_ROBOT_TICKS = 2_000_000_000
#: goals longer than this (characters) are refused before parsing
MAX_REQUEST_CHARS = 1_000_000
#: ids longer than this are refused
MAX_ID_CHARS = 200
#: the largest trial index (far beyond any real run, well inside int64)
MAX_TRIAL_INDEX = 2**62
#: the longest `done` reply a goal may need (characters); a longer one is refused: split it
MAX_REPLY_CHARS = 4_000_000
#: the final replies a worker keeps, in characters over all of them (and at most KEEP_REPLIES)
MAX_KEPT_REPLY_CHARS = 32_000_000
KEEP_REPLIES = 256
#: the keys of a goal and of a cancel; any other is refused by name
GOAL_KEYS = ("schema", "op", "id", "controller", "profile", "overrides", "seed", "evaluation",
             "trials", "trial_indices", "initial_states")
CANCEL_KEYS = ("schema", "op", "id")

STATUSES = ("accepted", "busy", "refused", "progress", "done", "cancelled", "failed")
FINAL = ("busy", "refused", "done", "cancelled", "failed")


@dataclasses.dataclass
class EvaluateJob:
    id: str
    cfg: object
    spec: object
    seed: int
    evaluation: int
    trials: np.ndarray
    initial_states: np.ndarray | None
    sha256: str = ""

    @property
    def robot_ticks(self) -> int:
        return int(self.trials.size) * int(self.cfg.n_steps) * int(self.cfg.robots)


class RequestError(ValueError):
    """A refused request: the one-line reason, and the id when it could be read."""

    def __init__(self, reason: str, id: str = ""):
        super().__init__(reason)
        self.id = id


def text_sha256(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8", "surrogatepass")).hexdigest()


def _int_field(data, key, lo, hi, default=None):
    value = data.get(key, default)
    if isinstance(value, int) and abs(value) >= 10**30:
        value = "a huge integer"  # refused, and named in a short line
    return check_int(key, value, lo, hi)


def read_envelope(text) -> tuple[str, str, dict]:
    """(op, id, data) of a request message; RequestError for anything unreadable."""
    if not isinstance(text, str):
        raise RequestError("the request is not a string")
    if len(text) > MAX_REQUEST_CHARS:
        raise RequestError(f"the request is {len(text)} characters: at most {MAX_REQUEST_CHARS}")
    try:
        data = json.loads(text)
    except RecursionError:
        raise RequestError("the request is nested too deeply") from None
    except (ValueError, TypeError) as exc:
        raise RequestError(f"the request is not valid JSON ({str(exc)[:80]})") from None
    if not isinstance(data, dict):
        raise RequestError(f"expected a JSON object with schema {SCHEMA_EVALUATE_REQUEST!r}")
    # the id first: a refusal of an old schema still reaches the client that waits on it
    id = data.get("id")
    readable = isinstance(id, str) and 0 < len(id) <= MAX_ID_CHARS
    if data.get("schema") != SCHEMA_EVALUATE_REQUEST:
        shown = str(data.get("schema"))[:60]
        raise RequestError(f"schema = {shown!r} is not allowed: {SCHEMA_EVALUATE_REQUEST!r}",
                           id if readable else "")
    if not readable:
        raise RequestError(f"id is not allowed: a non-empty string of at most {MAX_ID_CHARS} "
                           "characters")
    op = data.get("op", "evaluate")
    if op not in ("evaluate", "cancel"):
        raise RequestError(f"op = {str(op)[:40]!r} is not allowed: evaluate or cancel", id)
    known = GOAL_KEYS if op == "evaluate" else CANCEL_KEYS
    unknown = sorted(str(k)[:40] for k in data if k not in known)
    if unknown:
        from kilobot_sim.config import did_you_mean

        raise RequestError(f"{unknown[0]} is not allowed: a key of a {op} message"
                           + did_you_mean(unknown[0], known) + " (" + ", ".join(known) + ")", id)
    return op, id, data


def parse_job(data: dict, id: str, sha256: str = "",
              max_robot_ticks: int = MAX_REQUEST_ROBOT_TICKS) -> EvaluateJob:
    """Check a goal's fields; RequestError with a one-line reason naming the field. Any
    exception raised while checking becomes a refusal: no input escapes as an exception."""
    try:
        return _parse_job(data, id, sha256, max_robot_ticks)
    except RequestError:
        raise
    except RecursionError:
        raise RequestError("a field is nested too deeply", id) from None
    except Exception as exc:  # noqa: BLE001 - any input error is a refusal, never a crash
        reason = str(exc).splitlines()[0][:300] if str(exc) else type(exc).__name__
        raise RequestError(reason, id) from None


def _parse_job(data, id, sha256, max_robot_ticks) -> EvaluateJob:
    from kilobot_controllers.specs import spec_from_dict
    from kilobot_sim.config import DEFAULT_PROFILE, PROFILES, ConfigError, load_profile

    try:
        profile = data.get("profile", DEFAULT_PROFILE)
        if profile not in PROFILES:
            raise ValueError(f"profile = {str(profile)[:40]!r} is not allowed: one of "
                             f"{', '.join(PROFILES)}")
        overrides = data.get("overrides", {})
        if not isinstance(overrides, dict):
            raise ValueError("overrides is not allowed: a JSON object of profile keys")
        cfg = load_profile(profile, **overrides)
        controller = data.get("controller")
        if isinstance(controller, dict) and isinstance(controller.get("genome"), list):
            if any(isinstance(g, int) and not 0 <= g <= 2 for g in controller["genome"]):
                raise ValueError("genome is not allowed: a list of integers 0, 1 or 2")
        spec = spec_from_dict(controller)
        seed = _int_field(data, "seed", 0, SEED_MAX)
        evaluation = _int_field(data, "evaluation", 0, SEED_MAX, 0)
        if "trial_indices" in data:
            idx = data["trial_indices"]
            if (not isinstance(idx, list) or not idx or len(idx) > MAX_REQUEST_TRIALS
                    or not all(isinstance(i, int) and not isinstance(i, bool)
                               and 0 <= i <= MAX_TRIAL_INDEX for i in idx)):
                raise ValueError(f"trial_indices is not allowed: 1 to {MAX_REQUEST_TRIALS} "
                                 f"integers from 0 to 2^62")
            trials = np.array(idx, np.int64)
        else:
            trials = np.arange(_int_field(data, "trials", 1, MAX_REQUEST_TRIALS), dtype=np.int64)
        states = data.get("initial_states")
        if states is not None:
            if (not isinstance(states, list) or len(states) != cfg.robots
                    or not all(isinstance(row, list) and len(row) == spec.n_nodes
                               and all(v in (0, 1) and not isinstance(v, bool) for v in row)
                               for row in states)):
                raise ValueError(f"initial_states is not allowed: {cfg.robots} x {spec.n_nodes} "
                                 "bits (robots x nodes)")
            states = np.array(states, np.uint8)
    except ConfigError as exc:
        raise RequestError(str(exc), id) from None
    except (TypeError, ValueError, OverflowError) as exc:
        raise RequestError(str(exc).splitlines()[0][:300] if str(exc) else type(exc).__name__,
                           id) from None
    job = EvaluateJob(id, cfg, spec, seed, evaluation, trials, states, sha256)
    if job.robot_ticks > max_robot_ticks:
        raise RequestError(f"cost = {job.robot_ticks:.3g} robot-ticks ({trials.size} trials x "
                           f"{cfg.n_steps} steps x {cfg.robots} robots) is not allowed: at most "
                           f"{max_robot_ticks:.3g} per request; split it", id)
    size = reply_chars_bound(job)
    if size > MAX_REPLY_CHARS:
        raise RequestError(f"reply size = {size:.3g} characters ({trials.size} trials x "
                           f"{cfg.robots} robots) is not allowed: at most {MAX_REPLY_CHARS:.3g} "
                           "per request; split it", id)
    return job


def reply_chars_bound(job: EvaluateJob) -> int:
    """An upper bound on the length of a goal's `done` reply: per trial its index, every robot's
    first passage step (at most n_steps, or -1) and the three segment tallies, with separators,
    plus the envelope and the fit."""
    step = len(str(max(int(job.cfg.n_steps), 1))) + 2  # "123456, "
    tally = 3 * (len(str(int(job.cfg.n_steps) * 1000)) + 2) + 4
    index = len(str(int(job.trials.max()))) + 2 if job.trials.size else 0
    return int(job.trials.size) * (int(job.cfg.robots) * step + 4 + tally + index) + 2000


def request_text(id: str, controller: dict, seed: int, trials=None, trial_indices=None,
                 evaluation: int = 0, profile: str = "argos", overrides: dict | None = None,
                 initial_states=None) -> str:
    data = {"schema": SCHEMA_EVALUATE_REQUEST, "op": "evaluate", "id": id,
            "controller": controller, "profile": profile, "overrides": overrides or {},
            "seed": seed, "evaluation": evaluation}
    if trial_indices is not None:
        data["trial_indices"] = [int(i) for i in trial_indices]
    else:
        data["trials"] = trials
    if initial_states is not None:
        data["initial_states"] = np.asarray(initial_states).astype(int).tolist()
    return json.dumps(data)


def request_of(id: str, job) -> str:
    """The goal text of a kilobot_sim.jobs.Job."""
    return request_text(id, job.controller, seed=job.seed, trial_indices=job.trial_indices,
                        evaluation=job.evaluation, profile=job.profile, overrides=job.overrides,
                        initial_states=job.initial_states)


def cancel_text(id: str) -> str:
    return json.dumps({"schema": SCHEMA_EVALUATE_REQUEST, "op": "cancel", "id": id})


def reply_text(id: str, status: str, sha256: str = "", **fields) -> str:
    return json.dumps({"schema": SCHEMA_EVALUATE_REPLY, "id": id, "status": status,
                       "request_sha256": sha256, **fields})


#: the fields of a `done` reply that make a unit's result (the rest is the envelope)
RESULT_FIELDS = ("first_passage_steps", "step_s", "n_steps", "segments", "fit", "engine_s",
                 "engine_cpu_s", "threads")


def done_text(job: EvaluateJob, records, fit, engine_s: float, engine_cpu_s: float | None = None,
              threads: int = 1) -> str:
    segments = None if records.segments is None else records.segments.tolist()
    return reply_text(job.id, "done", job.sha256, trials=records.trials.tolist(),
                      first_passage_steps=records.first_passage_steps.tolist(),
                      step_s=records.step_s, n_steps=records.n_steps, segments=segments,
                      fit=fit.summary(json_safe=True), engine_s=engine_s,
                      engine_cpu_s=engine_s * threads if engine_cpu_s is None else engine_cpu_s,
                      threads=threads)


def result_of(reply: dict) -> dict:
    """A `done` reply as the unit result a local run stores: the result fields only."""
    return {"ok": True, **{k: reply[k] for k in RESULT_FIELDS if k in reply}}


def parse_reply(text: str) -> dict | None:
    """A reply as a dict, or None if it is not one (a client ignores what it cannot read)."""
    try:
        data = json.loads(text)
    except (ValueError, TypeError, RecursionError):
        return None
    if (not isinstance(data, dict) or data.get("schema") != SCHEMA_EVALUATE_REPLY
            or data.get("status") not in STATUSES or not isinstance(data.get("id"), str)):
        return None
    return data
