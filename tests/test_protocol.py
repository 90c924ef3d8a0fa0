"""The evaluate protocol's envelope, without DDS: ids and sha256 on every reply that can carry
them, unknown keys refused by name, the reply's size bound, and the worker's reply cache capped
in characters (a worker served by a stand-in node that records what it publishes)."""
import json

import pytest

from msg_tools import evaluate as E
from msg_tools.contract import SCHEMA_EVALUATE_REQUEST

LMCRW = {"name": "lmcrw", "rho": 0.75, "alpha": 1.8}


def test_an_old_schema_goal_is_refused_with_its_id():
    """Before, its id came back as "" and its client waited for its timeout."""
    text = json.dumps({"schema": "kilobot-evaluate-request/1", "id": "old-1", "seed": 1})
    with pytest.raises(E.RequestError) as exc:
        E.read_envelope(text)
    assert exc.value.id == "old-1" and "schema" in str(exc.value)


@pytest.mark.parametrize("key, op", [("overides", "evaluate"), ("trial", "evaluate"),
                                     ("seed", "cancel")])
def test_an_unknown_key_is_refused_by_name(key, op):
    data = {"schema": SCHEMA_EVALUATE_REQUEST, "op": op, "id": "k", key: 1}
    with pytest.raises(E.RequestError) as exc:
        E.read_envelope(json.dumps(data))
    assert str(exc.value).startswith(f"{key} is not allowed") and exc.value.id == "k"
    if key == "overides":
        assert "did you mean overrides" in str(exc.value)


def parse(text):
    """A goal's text to its job, as the worker reads it: the envelope, then the job."""
    op, id, data = E.read_envelope(text)
    assert op == "evaluate"
    return E.parse_job(data, id, E.text_sha256(text), E.MAX_REQUEST_ROBOT_TICKS)


def test_a_goal_whose_reply_would_pass_the_size_bound_is_refused():
    """A cheap goal (100 000 one-second trials) made a 9 MB reply."""
    text = E.request_text("big", LMCRW, seed=1, trials=100_000, overrides={"trial_length_s": 1.0})
    with pytest.raises(E.RequestError) as exc:
        parse(text)
    assert "reply size" in str(exc.value) and exc.value.id == "big"
    job = parse(E.request_text("ok", LMCRW, seed=1, trials=100))
    assert E.reply_chars_bound(job) <= E.MAX_REPLY_CHARS


def test_the_size_bound_holds_for_a_real_reply():
    from kilobot_sim.engine import simulate
    from kilobot_sim.survival import fit_records

    job = parse(E.request_text("r", LMCRW, seed=1, trials=4,
                               overrides={"trial_length_s": 20.0}))
    rec = simulate(job.cfg, job.spec, job.seed, job.trials)
    text = E.done_text(job, rec, fit_records(rec, mle=False), 0.1, 0.1, 2)
    assert len(text) <= E.reply_chars_bound(job)


class _Recorder:
    """A stand-in for the simulator node: publishers record, the rest does nothing."""

    def __init__(self):
        self.sent = []

    def get_logger(self):
        class Log:
            def __getattr__(self, name):
                return lambda *a, **k: None
        return Log()

    def create_publisher(self, *args, **kwargs):
        recorder = self

        class Pub:
            def publish(self, msg):
                recorder.sent.append(json.loads(msg.data))
        return Pub()

    def create_subscription(self, *args, **kwargs):
        return None

    def create_timer(self, *args, **kwargs):
        return None


@pytest.fixture
def worker():
    from kilobot_sim.nodes.simulator import EvaluateWorker

    node = _Recorder()
    w = EvaluateWorker(node, 16, E.MAX_REQUEST_ROBOT_TICKS, 20_000_000)
    yield w, node
    w.stop()


@pytest.mark.parametrize("text", ["{not json", json.dumps([1, 2]),
                                  json.dumps({"schema": "old/1", "id": "x"}),
                                  json.dumps({"schema": SCHEMA_EVALUATE_REQUEST, "id": ""}),
                                  json.dumps({"schema": SCHEMA_EVALUATE_REQUEST, "id": "u",
                                              "overides": {}})])
def test_every_refusal_carries_the_sha256_of_what_was_sent(worker, text):
    """Before, refusals decided before the goal was parsed carried an empty sha256."""
    w, node = worker
    w._on_request(text)
    reply = node.sent[-1]
    assert reply["status"] == "refused" and reply["request_sha256"] == E.text_sha256(text)
    if '"id": "x"' in text or '"id": "u"' in text:
        assert reply["id"] in ("x", "u")


def test_the_reply_cache_is_capped_in_characters(worker, monkeypatch):
    """Before, a worker kept its last 256 final replies whatever their size."""
    w, node = worker
    monkeypatch.setattr(w, "KEEP_FINISHED_CHARS", 10_000)
    for i in range(20):
        w._finish(f"g{i}", "sha", "x" * 3000)
    assert w.finished_chars == sum(len(t) for _, t in w.finished.values()) <= 10_000
    assert list(w.finished) == ["g17", "g18", "g19"]
    w._finish("huge", "sha", "y" * 50_000)  # one reply over the cap is still kept alone
    assert list(w.finished) == ["huge"] and w.finished_chars == 50_000
