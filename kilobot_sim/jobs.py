"""A unit of work as one value, whichever backend runs it.

A `Job` is what a study or the GA asks for: a controller request on trials of (seed, evaluation)
in one world (a profile and its overrides), with the robots' initial network states where they
are fixed. The in-process batch engine runs `job.unit()`; the ROS worker pool sends
`msg_tools.evaluate.request_of(id, job)`; the results store keys and keeps `job.as_dict()`. No ROS
here.
"""
from __future__ import annotations

import dataclasses
import json


@dataclasses.dataclass(frozen=True)
class Job:
    controller: dict  # a controller request (kilobot_controllers.specs.spec_from_dict)
    seed: int
    evaluation: int
    trial_indices: tuple[int, ...]
    profile: str
    overrides: dict = dataclasses.field(default_factory=dict)
    initial_states: tuple[tuple[int, ...], ...] | None = None  # robots x nodes bits

    def __post_init__(self):
        object.__setattr__(self, "trial_indices", tuple(int(i) for i in self.trial_indices))
        if self.initial_states is not None:
            object.__setattr__(self, "initial_states", tuple(
                tuple(int(v) for v in row) for row in self.initial_states))

    def as_dict(self) -> dict:
        """The job as the store keeps it and its key digests it (lists, as JSON reads back)."""
        return {"controller": self.controller, "seed": self.seed, "evaluation": self.evaluation,
                "trial_indices": list(self.trial_indices), "profile": self.profile,
                "overrides": self.overrides,
                "initial_states": None if self.initial_states is None
                else [list(row) for row in self.initial_states]}

    @classmethod
    def from_dict(cls, data: dict) -> Job:
        """A job from as_dict()'s mapping (a stored unit's request; its other keys, such as the
        world config stored beside it, are not the job's). KeyError for a missing field."""
        return cls(**{f.name: data[f.name] for f in dataclasses.fields(cls)})

    @property
    def world_key(self) -> str:
        """The world the job runs in, one way spelt: jobs of one world share a kernel call."""
        return json.dumps([self.profile, self.overrides], sort_keys=True)

    def cfg(self):
        from kilobot_sim.config import load_profile

        return load_profile(self.profile, **self.overrides)

    def unit(self):
        """The engine's unit of this job (engine.simulate_many runs many at once)."""
        import numpy as np

        from kilobot_controllers.specs import spec_from_dict
        from kilobot_sim.engine import Unit

        return Unit(spec_from_dict(self.controller), self.seed, np.asarray(self.trial_indices),
                    self.evaluation, None if self.initial_states is None
                    else np.asarray(self.initial_states))
