"""The lockstep barrier's timing and the robots' answers to ticks, without middleware.

ReplyClock decides, for one tick at a time, when the simulator sends the tick again and when a
silent robot counts as failed: the timeout is max(reply_timeout_s, TIMEOUT_FACTOR x a high
quantile of the recent ticks' reply times), so a machine that is slow for everyone (a CPU hog,
twenty processes on two cores) stretches it, and only a robot that stays silent far beyond
what its peers need fails the trial. Before enough ticks are measured it is at least
UNMEASURED_TIMEOUT_S.

TickAnswers is a robot's side: it answers each tick of a trial once from its controller, and a
tick sent again with the answer it gave, so a re-sent tick never advances the controller.
"""
from __future__ import annotations

from collections import deque

import numpy as np

#: the timeout is at least this many times the QUANTILE of the last WINDOW ticks' reply times
TIMEOUT_FACTOR = 20.0
#: a tick is sent again after this many times that quantile without every answer (and at most
#: every RESEND_MIN_S), until the timeout
RESEND_FACTOR = 4.0
RESEND_MIN_S = 0.05
QUANTILE = 0.99
WINDOW = 256
REFRESH_EVERY = 16  # ticks between recomputations of the quantile
#: until REFRESH_EVERY ticks are measured (a run's first ticks, which also build the robots'
#: controllers) the timeout is at least this
UNMEASURED_TIMEOUT_S = 2.0


class ReplyClock:
    """Per tick: start(now), then due(now) -> "wait", "resend" or "expired" until answered(now).
    Times are plain seconds (a monotonic clock), so the schedule is testable without one."""

    def __init__(self, reply_timeout_s: float):
        if not reply_timeout_s > 0:
            raise ValueError(f"reply_timeout_s = {reply_timeout_s!r}: expected a number > 0")
        self.reply_timeout_s = float(reply_timeout_s)
        self.latencies: deque = deque(maxlen=WINDOW)
        self.high_s = 0.0  # the QUANTILE of the recent reply times
        self._since_refresh = 0
        self.sent_at = self.last_send = 0.0
        self.resends = 0  # in all, for the trial's log line
        self.slowest_s = 0.0  # the longest reply time so far, for the same

    @property
    def timeout_s(self) -> float:
        if len(self.latencies) < REFRESH_EVERY:
            return max(self.reply_timeout_s, UNMEASURED_TIMEOUT_S)
        return max(self.reply_timeout_s, TIMEOUT_FACTOR * self.high_s)

    @property
    def resend_s(self) -> float:
        return min(self.timeout_s, max(RESEND_MIN_S, RESEND_FACTOR * self.high_s))

    def start(self, now: float) -> None:
        self.sent_at = self.last_send = now

    def due(self, now: float) -> str:
        if now - self.sent_at >= self.timeout_s:
            return "expired"
        if now - self.last_send >= self.resend_s:
            self.last_send = now
            self.resends += 1
            return "resend"
        return "wait"

    def wait_s(self, now: float) -> float:
        """Until the next re-send or the timeout, whichever comes first (never negative)."""
        return max(0.0, min(self.sent_at + self.timeout_s, self.last_send + self.resend_s) - now)

    def answered(self, now: float) -> None:
        self.latencies.append(now - self.sent_at)
        self.slowest_s = max(self.slowest_s, now - self.sent_at)
        self._since_refresh += 1
        if self._since_refresh >= REFRESH_EVERY or len(self.latencies) < REFRESH_EVERY:
            self.high_s = float(np.quantile(np.fromiter(self.latencies, float), QUANTILE))
            self._since_refresh = 0


class TickError(Exception):
    """A tick this robot cannot answer (it joined a trial late, or a tick came out of order)."""


class TickAnswers:
    """A robot's answers: make_controller(seed, evaluation, trial) gives an object with
    mode_at(step) (steps 0, 1, 2, ... in order); answer(key, step) returns the mode for that tick,
    the same mode again for a tick sent again, and raises TickError for any other step."""

    def __init__(self, make_controller):
        self.make_controller = make_controller
        self.key = None
        self.controller = None
        self.last = None  # (key, step, mode) of the last answer

    def answer(self, key: tuple, step: int) -> int:
        if self.last is not None and self.last[:2] == (key, step):
            return self.last[2]  # a re-sent tick: the same command, the controller stays put
        if key != self.key or step == 0:
            if step != 0:
                raise TickError(f"joined trial {key[2]} at step {step}: not answering")
            self.key, self.controller = key, self.make_controller(*key)
        expected = self.controller.next_step
        if step != expected:
            raise TickError(f"tick {step} out of order (expected {expected})")
        mode = self.controller.mode_at(step)
        self.last = (key, step, mode)
        return mode
