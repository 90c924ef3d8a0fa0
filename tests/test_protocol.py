"""The evaluate protocol without ROS: the envelope (ids and sha256 on every reply that can carry
them, unknown keys refused by name, the reply's size bound) and the two state machines of
kilobot_sim.nodes.protocol driven by hand-built strings: the worker's server (re-sent and reused
ids, cancel while queued or running, busy, the reply cache) and the client's pool (replies of
other ids or hashes ignored, re-send until acknowledged, a silent or vanished worker's goal
moved to another, busy asked again, results in request order)."""
import json

import pytest

from kilobot_sim.nodes.protocol import EvaluateServer, PoolCore
from msg_tools import evaluate as E
from msg_tools.evaluate import SCHEMA_EVALUATE_REQUEST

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


@pytest.fixture
def server():
    """The worker's protocol core, its replies recorded (no ROS, no thread)."""
    sent = []
    def send(text):
        sent.append(json.loads(text) if text.startswith("{") else text)

    yield EvaluateServer(send, lambda line: None, 2, E.MAX_REQUEST_ROBOT_TICKS), sent


def goal(id, seed=1, trials=4):
    return E.request_text(id, LMCRW, seed=seed, trials=trials)


@pytest.mark.parametrize("text", ["{not json", json.dumps([1, 2]),
                                  json.dumps({"schema": "old/1", "id": "x"}),
                                  json.dumps({"schema": SCHEMA_EVALUATE_REQUEST, "id": ""}),
                                  json.dumps({"schema": SCHEMA_EVALUATE_REQUEST, "id": "u",
                                              "overides": {}})])
def test_every_refusal_carries_the_sha256_of_what_was_sent(server, text):
    """Before, refusals decided before the goal was parsed carried an empty sha256."""
    w, sent = server
    w.on_request(text)
    reply = sent[-1]
    assert reply["status"] == "refused" and reply["request_sha256"] == E.text_sha256(text)
    if '"id": "x"' in text or '"id": "u"' in text:
        assert reply["id"] in ("x", "u")


@pytest.mark.parametrize("text, word", [
    (E.request_text("g70", {"name": "bn", "genome": [2**70] * 780}, seed=1, trials=2), "genome"),
    (E.request_text("t70", LMCRW, seed=1, trial_indices=[2**70]), "trial_indices"),
    ('{"schema": "%s", "id": "deep", "x": %s%s}' % (SCHEMA_EVALUATE_REQUEST, "[" * 100_000,
                                                    "]" * 100_000), "nested")])
def test_texts_that_killed_the_old_worker_are_refused_and_it_keeps_serving(server, text, word):
    """2**70 in a genome or a trial index and JSON nested 100 000 deep ended the worker of the
    string protocol; no typed goal carries them, but the server's texts still may."""
    w, sent = server
    w.on_request(text)
    assert sent[-1]["status"] == "refused" and word in sent[-1]["reason"], sent[-1]
    w.on_request(goal("after"))
    assert sent[-1]["id"] == "after" and sent[-1]["status"] == "accepted"


def test_the_reply_cache_is_capped_in_characters(server, monkeypatch):
    """Before, a worker kept its last 256 final replies whatever their size."""
    w, _ = server
    monkeypatch.setattr(w, "KEEP_FINISHED_CHARS", 10_000)
    for i in range(20):
        w.finish(f"g{i}", "sha", "x" * 3000)
    assert w.finished_chars == sum(len(t) for _, t in w.finished.values()) <= 10_000
    assert list(w.finished) == ["g17", "g18", "g19"]
    w.finish("huge", "sha", "y" * 50_000)  # one reply over the cap is still kept alone
    assert list(w.finished) == ["huge"] and w.finished_chars == 50_000


# ---- the server's state machine ------------------------------------------------------------------
def test_a_re_sent_goal_is_acknowledged_once_queued_and_answered_from_the_cache_once_done(server):
    w, sent = server
    text = goal("a")
    w.on_request(text)
    w.on_request(text)
    assert [r["status"] for r in sent] == ["accepted", "accepted"] and len(w.queue) == 1
    job = w.next_job()
    w.on_request(text)  # running: acknowledged, not queued again
    assert sent[-1]["status"] == "accepted" and not w.queue
    w.job_ended(job, E.reply_text("a", "done", job.sha256, note="final"))
    w.on_request(text)  # finished: the stored final reply again, not a second run
    assert sent[-1] == sent[-2] and sent[-1]["note"] == "final"
    assert not w.queue and w.running is None


def test_an_id_reused_by_another_goal_is_refused_while_queued_and_after(server):
    w, sent = server
    w.on_request(goal("a", seed=1))
    w.on_request(goal("a", seed=2))
    assert sent[-1]["status"] == "refused" and "in use by another goal" in sent[-1]["reason"]
    assert sent[-1]["request_sha256"] == E.text_sha256(goal("a", seed=2))
    job = w.next_job()
    w.job_ended(job, E.reply_text("a", "done", job.sha256))
    w.on_request(goal("a", seed=2))
    assert sent[-1]["status"] == "refused" and "used by another goal" in sent[-1]["reason"]


def test_cancel_while_queued_answers_at_once_and_while_running_asks_the_runner(server):
    w, sent = server
    w.on_request(goal("a"))
    w.on_request(goal("b"))
    w.on_request(E.cancel_text("b"))
    assert sent[-1]["status"] == "cancelled" and sent[-1]["trials_done"] == 0
    assert [j.id for j in w.queue] == ["a"]
    job = w.next_job()
    assert not w.should_stop()
    w.on_request(E.cancel_text("a"))
    assert w.should_stop() and sent[-1]["status"] == "cancelled"  # b's: a answers later
    w.on_request(E.cancel_text("nobody"))
    assert sent[-1]["status"] == "refused" and "no such goal" in sent[-1]["reason"]
    w.job_ended(job, E.reply_text("a", "cancelled", job.sha256, trials_done=2))
    w.on_request(E.cancel_text("a"))  # cancelled again: its final reply
    assert sent[-1]["id"] == "a" and sent[-1]["trials_done"] == 2


def test_a_full_queue_answers_busy_and_takes_the_goal_later(server):
    w, sent = server  # at most 2 wait
    for id in "abc":
        w.on_request(goal(id))
    assert [r["status"] for r in sent] == ["accepted", "accepted", "busy"]
    assert sent[-1]["id"] == "c" and "send it again later" in sent[-1]["reason"]
    w.next_job()
    w.on_request(goal("c"))
    assert sent[-1]["status"] == "accepted" and sent[-1]["queued"] == 2


def test_a_refusing_server_answers_new_goals_busy_and_keeps_those_it_holds(server):
    """An inactive lifecycle worker: each new goal busy with the reason, the queued one still
    runs, a re-sent or cancelled goal it holds is answered as before; then it accepts again."""
    w, sent = server
    w.on_request(goal("a"))
    w.on_request(goal("b"))
    w.refusing = "the worker is inactive"
    w.on_request(goal("c"))
    assert sent[-1]["status"] == "busy" and sent[-1]["reason"] == "the worker is inactive"
    w.on_request(goal("a"))  # re-sent while queued: acknowledged, not refused
    assert sent[-1]["status"] == "accepted" and [j.id for j in w.queue] == ["a", "b"]
    w.on_request(E.cancel_text("b"))
    assert sent[-1]["status"] == "cancelled"
    job = w.next_job()
    assert job.id == "a"  # accepted before: it runs
    w.refusing = None
    w.on_request(goal("c"))
    assert sent[-1]["status"] == "accepted" and [j.id for j in w.queue] == ["c"]


def test_progress_and_heartbeat_name_the_running_goal(server):
    w, sent = server
    w.on_request(goal("a", trials=4))
    w.heartbeat()
    assert len(sent) == 1  # nothing runs yet
    job = w.next_job()
    w.progress(job, 2)
    w.heartbeat()
    assert [(r["status"], r["trials_done"]) for r in sent[1:]] == [("progress", 2)] * 2
    w.progress(job, 4)  # the last chunk: the result says it
    assert len(sent) == 3


def test_a_stopped_server_hands_out_no_more_goals(server):
    w, _ = server
    w.on_request(goal("a"))
    w.stop()
    assert w.next_job() is None and w.should_stop()


# ---- the pool's state machine ----------------------------------------------------------------------
def pool(**kw):
    sent, warned = [], []
    core = PoolCore("me", lambda w, text: sent.append((w.name, json.loads(text))), warned.append,
                    job_timeout_s=10.0, resend_s=2.0, gone_s=1.0, **kw)
    return core, sent, warned


def reply(goal_text, status, **fields):
    data = json.loads(goal_text)
    return E.reply_text(data["id"], status, E.text_sha256(goal_text), **fields)


def test_the_pool_takes_only_replies_with_its_id_and_hash_and_orders_results():
    core, sent, _ = pool()
    a, b = core.add_worker("/a"), core.add_worker("/b")
    core.start([goal("x", seed=1), goal("x", seed=2)])
    core.advance(a, True, 0.0)
    core.advance(b, True, 0.0)
    (na, ga), (nb, gb) = sent
    assert (na, nb) == ("/a", "/b") and ga["id"] != gb["id"] and ga["id"].startswith("me/")
    ta, tb = a.text, b.text
    core.on_reply(a, E.reply_text("someone-else/1", "done", E.text_sha256(ta)), 0.1)
    core.on_reply(a, E.reply_text(ga["id"], "done", "0" * 64), 0.1)  # a hash mismatch
    assert core.ignored == 2 and not core.results
    core.on_reply(b, reply(tb, "done", n=2), 0.2)
    core.on_reply(a, reply(ta, "done", n=1), 0.3)
    assert core.complete and [r["n"] for r in core.ordered_results()] == [1, 2]


def test_the_pool_re_sends_until_acknowledged_with_the_same_id():
    core, sent, _ = pool()
    a = core.add_worker("/a")
    core.start([goal("x")])
    core.advance(a, True, 0.0)
    core.advance(a, True, 1.0)
    core.advance(a, True, 2.5)
    assert len(sent) == 2 and sent[0] == sent[1]
    core.on_reply(a, reply(a.text, "accepted", queued=0), 2.6)
    core.advance(a, True, 5.0)
    assert len(sent) == 2


def test_a_silent_or_vanished_worker_loses_its_goal_to_another():
    core, sent, warned = pool()
    a, b = core.add_worker("/a"), core.add_worker("/b")
    core.start([goal("x"), goal("y")])
    core.advance(a, True, 0.0)
    core.advance(b, True, 0.0)
    core.on_reply(a, reply(a.text, "accepted", queued=0), 0.1)
    core.on_reply(b, reply(b.text, "accepted", queued=0), 0.1)
    core.advance(a, True, 10.2)  # silent past job_timeout_s
    assert not a.alive and list(core.pending) == [0] and "did not answer job 0" in warned[-1]
    core.advance(b, False, 10.3)
    core.advance(b, False, 11.5)  # off the graph for more than gone_s
    assert not b.alive and list(core.pending) == [1, 0] and "left the ROS graph" in warned[-1]
    c = core.add_worker("/c")
    core.advance(c, True, 12.0)
    assert sent[-1][0] == "/c" and sent[-1][1]["id"] == sent[1][1]["id"]  # y, with its own id


def test_a_busy_worker_is_asked_again_half_a_second_later_and_a_refusal_raises():
    core, sent, _ = pool()
    a = core.add_worker("/a")
    core.start([goal("x")])
    core.advance(a, True, 0.0)
    core.on_reply(a, reply(a.text, "busy", reason="full"), 0.1)
    core.advance(a, True, 0.3)
    assert len(sent) == 1
    core.advance(a, True, 0.7)
    assert len(sent) == 2
    with pytest.raises(RuntimeError, match="refused job 0: bad"):
        core.on_reply(a, reply(a.text, "refused", reason="bad"), 0.8)


def test_outstanding_goals_are_cancelled_by_id():
    core, sent, _ = pool()
    a = core.add_worker("/a")
    core.start([goal("x")])
    core.advance(a, True, 0.0)
    core.cancel_outstanding()
    assert sent[-1][1] == {"schema": SCHEMA_EVALUATE_REQUEST, "op": "cancel",
                           "id": sent[0][1]["id"]}
    assert a.job is None


def test_the_pool_checks_the_digest_its_transport_gives():
    """Over the Evaluate action the sha256 is that of the goal as the worker reads it, not of
    the pool's text: a reply with the text's own sha256 is then someone else's."""
    core, sent, _ = pool(digest=lambda text: "d" + E.text_sha256(text)[1:])
    a = core.add_worker("/a")
    core.start([goal("x")])
    core.advance(a, True, 0.0)
    core.on_reply(a, reply(a.text, "done", n=1), 0.1)
    assert core.ignored == 1 and not core.complete
    core.on_answer(a, {"id": a.id, "status": "done", "request_sha256": core.digest(a.text), "n": 1},
                   0.2)
    assert core.complete and core.ordered_results()[0]["n"] == 1
