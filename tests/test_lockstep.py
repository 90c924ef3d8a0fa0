"""The lockstep barrier's schedule and a robot's answers to re-sent ticks, without DDS (the node
graph's own tests are in test_ros_graph.py)."""
import pytest

from kilobot_sim.nodes import lockstep as L


def _run_tick(clock, start, answer_after):
    """One tick on a simulated clock in steps of 1 ms: the events until it is answered or
    expires, and the time it ended."""
    clock.start(start)
    events, now = [], start
    while now - start < answer_after:
        due = clock.due(now)
        if due != "wait":
            events.append((due, round(now - start, 3)))
        if due == "expired":
            return events, now
        now += 0.001
    clock.answered(now)
    return events, now


def test_a_fast_machine_keeps_the_configured_timeout_and_sends_nothing_again():
    clock = L.ReplyClock(2.0)
    now = 0.0
    for _ in range(300):
        events, now = _run_tick(clock, now, 0.002)
        assert events == []
    assert clock.timeout_s == 2.0 and clock.resends == 0


def test_a_late_tick_is_sent_again_until_the_timeout_then_expires():
    clock = L.ReplyClock(3.0)
    events, _ = _run_tick(clock, 0.0, 10.0)
    resends = [t for e, t in events if e == "resend"]
    assert events[-1] == ("expired", pytest.approx(3.0, abs=0.002))
    # every RESEND_MIN_S while nothing is measured yet, and never after the timeout
    assert resends[0] == pytest.approx(L.RESEND_MIN_S, abs=0.002)
    assert len(resends) == pytest.approx(3.0 / L.RESEND_MIN_S - 1, abs=1)


def test_the_first_ticks_wait_longer_than_a_tiny_timeout_then_it_applies():
    """Before any reply time is measured a timeout of 10 ms would fail the first tick, which
    also builds every robot's controller; once measured, fast replies bring it down to 20 x
    their reply time (a few ms here)."""
    clock = L.ReplyClock(0.01)
    events, now = _run_tick(clock, 0.0, 0.5)
    assert "expired" not in [e for e, _ in events] and clock.timeout_s == L.UNMEASURED_TIMEOUT_S
    for _ in range(L.WINDOW):
        _, now = _run_tick(clock, now, 0.002)
    assert clock.timeout_s == L.TIMEOUT_FACTOR * clock.high_s and clock.high_s < 0.005
    events, now = _run_tick(clock, now, 1.0)
    assert events[-1] == ("expired", pytest.approx(clock.timeout_s, abs=0.002))


def test_the_timeout_scales_with_the_measured_reply_times():
    """A loaded machine: every tick takes 0.2 s; a tick answered after 3 s (a stall past the
    configured 1 s) does not fail, one silent past 20 x 0.2 s does."""
    clock = L.ReplyClock(1.0)
    now = 0.0
    for _ in range(100):
        events, now = _run_tick(clock, now, 0.2)
        assert all(e == "resend" for e, _ in events)
    assert clock.timeout_s == pytest.approx(L.TIMEOUT_FACTOR * 0.2, rel=0.02)
    events, now = _run_tick(clock, now, 3.0)
    assert "expired" not in [e for e, _ in events]
    assert [e for e, _ in events].count("resend") >= 2
    events, now = _run_tick(clock, now, 60.0)
    assert events[-1][0] == "expired" and events[-1][1] == pytest.approx(clock.timeout_s, abs=0.01)


def test_one_long_stall_does_not_stretch_the_timeout_for_good():
    clock = L.ReplyClock(1.0)
    now = 0.0
    for _ in range(L.WINDOW):
        _, now = _run_tick(clock, now, 0.002)
    _, now = _run_tick(clock, now, 0.9)  # one slow tick among a window of fast ones
    for _ in range(L.REFRESH_EVERY):
        _, now = _run_tick(clock, now, 0.002)
    assert clock.timeout_s == 1.0


def test_wait_is_until_the_next_resend_or_the_timeout():
    clock = L.ReplyClock(0.12)
    clock.start(10.0)
    assert clock.wait_s(10.0) == pytest.approx(L.RESEND_MIN_S)
    assert clock.due(10.0 + L.RESEND_MIN_S) == "resend"
    assert clock.wait_s(10.08) == pytest.approx(0.02)  # the next re-send, at 10.10
    assert clock.wait_s(11.0) == 0.0


def test_a_timeout_that_is_not_positive_is_refused():
    with pytest.raises(ValueError, match="reply_timeout_s"):
        L.ReplyClock(0.0)


class _Counting:
    """A controller whose mode is its step count: a second advance shows at once."""
    made = 0

    def __init__(self, seed, evaluation, trial):
        _Counting.made += 1
        self.key, self.next_step = (seed, evaluation, trial), 0

    def mode_at(self, step):
        assert step == self.next_step
        self.next_step += 1
        return 100 * self.key[2] + step


def test_a_resent_tick_gets_the_same_answer_and_does_not_advance_the_controller():
    answers = L.TickAnswers(_Counting)
    key = (1, 0, 3)
    got = [answers.answer(key, s) for s in (0, 0, 1, 1, 1, 2, 3, 3, 4)]
    assert got == [300, 300, 301, 301, 301, 302, 303, 303, 304]
    assert answers.controller.next_step == 5


def test_the_real_controller_answers_a_resent_tick_as_the_batch_sequence():
    from kilobot_controllers.specs import LMCRWSpec, RobotController
    from kilobot_sim.config import load_profile

    cfg = load_profile("paper")
    spec = LMCRWSpec(0.75, 1.8)
    answers = L.TickAnswers(lambda s, e, t: RobotController(spec, cfg, s, e, t, 4))
    plain = RobotController(spec, cfg, 7, 2, 3, 4)
    expected = [plain.mode_at(s) for s in range(400)]
    got = []
    for s in range(400):
        got.append(answers.answer((7, 2, 3), s))
        if s % 7 == 0:  # re-sent ticks in between
            assert answers.answer((7, 2, 3), s) == got[-1]
    assert got == expected


def test_a_new_trial_starts_a_new_controller_and_odd_ticks_are_refused():
    _Counting.made = 0
    answers = L.TickAnswers(_Counting)
    assert answers.answer((1, 0, 0), 0) == 0
    assert answers.answer((1, 0, 0), 1) == 1
    with pytest.raises(L.TickError, match="out of order"):
        answers.answer((1, 0, 0), 5)
    with pytest.raises(L.TickError, match="joined trial 2 at step 4"):
        answers.answer((1, 0, 2), 4)
    assert answers.answer((1, 0, 2), 0) == 200
    assert answers.answer((1, 0, 0), 0) == 0  # the first trial again, from its start
    assert _Counting.made == 3
