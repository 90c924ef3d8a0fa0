"""The evaluate service's payloads: a versioned JSON request, checked, and its JSON result.

Request (schema kilobot-evaluate-request/1):
  {"schema": "kilobot-evaluate-request/1", "job": "any id",
   "controller": {"name": "lmcrw", "rho": 0.75, "alpha": 1.8}
               | {"name": "bn", "genome": [0, 1, 2, ...], "fold": "pairwise"}
               | {"name": "rbn", "nodes": 20, "network_seed": 3},
   "profile": "paper" | "argos", "overrides": {"trial_length_s": 600},
   "seed": 1, "evaluation": 0, "trials": 100  (or "trial_indices": [0, 5, 9]),
   "initial_states": [[0, 1, ...], ...]  (optional, robots x nodes)}
Result (schema kilobot-evaluate-result/1):
  {"schema": ..., "job": ..., "ok": true, "trials": [...], "first_passage_steps": [[...]],
   "step_s": 0.03125, "fit": {"t_f": ..., "lambda": ..., "k": ..., ...}, "engine_s": 1.2}
or {"schema": ..., "job": ..., "ok": false, "reason": "one line"}.
"""
from __future__ import annotations

import dataclasses
import json

import numpy as np

from msg_tools.contract import SCHEMA_EVALUATE_REQUEST, SCHEMA_EVALUATE_RESULT, parse_json

#: the largest batch one request may ask for (a paper-scale GA generation is 40 x 8 = 320)
MAX_REQUEST_TRIALS = 100_000


@dataclasses.dataclass
class EvaluateJob:
    job: str
    cfg: object
    spec: object
    seed: int
    evaluation: int
    trials: np.ndarray
    initial_states: np.ndarray | None


def _int_field(data, key, lo, hi, default=None):
    value = data.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ValueError(f"{key} = {value!r} is not allowed: an integer from {lo} to {hi}")
    return value


def parse_request(text: str) -> EvaluateJob:
    """Check a request; raise ValueError with a one-line reason naming the field."""
    from kilobot_controllers.specs import spec_from_dict
    from kilobot_sim.config import PROFILES, ConfigError, load_profile

    data = parse_json(text, SCHEMA_EVALUATE_REQUEST)
    try:
        job = str(data.get("job", ""))
        profile = data.get("profile", "paper")
        if profile not in PROFILES:
            raise ValueError(f"profile = {profile!r} is not allowed: one of {', '.join(PROFILES)}")
        overrides = data.get("overrides", {})
        if not isinstance(overrides, dict):
            raise ValueError("overrides is not allowed: a JSON object of profile keys")
        cfg = load_profile(profile, **overrides)
        spec = spec_from_dict(data.get("controller"))
        seed = _int_field(data, "seed", 0, 2**63 - 1)
        evaluation = _int_field(data, "evaluation", 0, 2**63 - 1, 0)
        if "trial_indices" in data:
            idx = data["trial_indices"]
            if (not isinstance(idx, list) or not idx or len(idx) > MAX_REQUEST_TRIALS
                    or not all(isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in idx)):
                raise ValueError(f"trial_indices is not allowed: 1 to {MAX_REQUEST_TRIALS} "
                                 "integers >= 0")
            trials = np.array(idx, np.int64)
        else:
            trials = np.arange(_int_field(data, "trials", 1, MAX_REQUEST_TRIALS), dtype=np.int64)
        states = data.get("initial_states")
        if states is not None:
            states = np.array(states)
            if states.shape != (cfg.robots, spec.n_nodes) or not np.isin(states, (0, 1)).all():
                raise ValueError(f"initial_states is not allowed: {cfg.robots} x {spec.n_nodes} "
                                 "bits (robots x nodes)")
            states = states.astype(np.uint8)
    except ConfigError as exc:
        raise ValueError(str(exc)) from None
    except TypeError as exc:
        raise ValueError(f"a field has the wrong type ({exc})") from None
    return EvaluateJob(job, cfg, spec, seed, evaluation, trials, states)


def request_text(job: str, controller: dict, seed: int, trials=None, trial_indices=None,
                 evaluation: int = 0, profile: str = "paper", overrides: dict | None = None,
                 initial_states=None) -> str:
    data = {"schema": SCHEMA_EVALUATE_REQUEST, "job": job, "controller": controller,
            "profile": profile, "overrides": overrides or {}, "seed": seed,
            "evaluation": evaluation}
    if trial_indices is not None:
        data["trial_indices"] = [int(i) for i in trial_indices]
    else:
        data["trials"] = trials
    if initial_states is not None:
        data["initial_states"] = np.asarray(initial_states).astype(int).tolist()
    return json.dumps(data)


def result_text(job: str, records, fit, engine_s: float) -> str:
    summary = fit.summary(json_safe=True)
    return json.dumps({"schema": SCHEMA_EVALUATE_RESULT, "job": job, "ok": True,
                       "trials": records.trials.tolist(),
                       "first_passage_steps": records.first_passage_steps.tolist(),
                       "step_s": records.step_s, "n_steps": records.n_steps,
                       "fit": summary, "engine_s": engine_s})


def refusal_text(job: str, reason: str) -> str:
    return json.dumps({"schema": SCHEMA_EVALUATE_RESULT, "job": job, "ok": False, "reason": reason})


def parse_result(text: str) -> dict:
    return parse_json(text, SCHEMA_EVALUATE_RESULT)
