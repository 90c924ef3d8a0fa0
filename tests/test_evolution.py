"""The GA core: seeded, ask/tell, operators within {0,1,2}, resume equals an uninterrupted run."""
import numpy as np
import pytest

from kilobot_sim.config import ConfigError, load_profile
from kilobot_sim.evolution import (Checkpoint, Evolution, EvolutionSettings, evaluate_locally,
                                   resume)

SETTINGS = EvolutionSettings(nodes=6, population=6, trials_per_individual=2, seed=3)
CFG = load_profile("argos", trial_length_s=120.0)


def run(generations, settings=SETTINGS):
    ev = Evolution(settings)
    batches = []
    for _ in range(generations):
        batch = ev.ask()
        batches.append(batch)
        ev.tell(*evaluate_locally(CFG, batch))
    return ev, batches


def test_genomes_valid_and_trials_shared_within_a_generation():
    ev, batches = run(3)
    for g, b in enumerate(batches):
        assert b.genomes.shape == (6, 6 * 6 + 6 * 5)
        assert set(np.unique(b.genomes)) <= {0, 1, 2}
        assert b.evaluation == g  # a new set of trials each generation, the same for everyone
        assert np.array_equal(b.initial_states, batches[0].initial_states)
    fixed = EvolutionSettings(nodes=6, population=6, trials_per_individual=2, seed=3,
                              new_trials_each_generation=False)
    _, fb = run(2, fixed)
    assert fb[0].evaluation == fb[1].evaluation == 0


def test_elitism_keeps_the_best_found_so_far():
    """pymoo ranks feasibility first (the found-fraction constraint), then t_f: the best so far
    never gets worse in that order. (Among infeasible networks a higher t_f with a smaller
    violation is better, so t_f alone may rise until one is feasible.)"""
    ev, _ = run(6)
    rank = [(h["best_violation"], h["best_t_f"] if h["best_feasible"] else 0.0)
            for h in ev.history]
    assert all(b2 <= b1 for b1, b2 in zip(rank, rank[1:]))
    assert ev.history[-1]["best_feasible"]


def test_same_seed_same_run():
    a, _ = run(3)
    b, _ = run(3)
    assert [h["t_f"] for h in a.history] == [h["t_f"] for h in b.history]


def test_resume_from_checkpoint_ends_like_an_uninterrupted_run(tmp_path):
    whole, _ = run(4)
    ck = Checkpoint(tmp_path / "ck.jsonl", SETTINGS)
    part, batches = run(2)
    ck.save(part, [b.digest for b in batches])
    resumed = Evolution(SETTINGS)
    digests = resume(resumed, ck.load())
    while resumed.generation < 4:
        batch = resumed.ask()
        resumed.tell(*evaluate_locally(CFG, batch))
        digests.append(batch.digest)
    assert [h["t_f"] for h in resumed.history] == [h["t_f"] for h in whole.history]
    assert np.array_equal(resumed.best_genome, whole.best_genome)


def test_checkpoint_of_other_settings_refused(tmp_path):
    ck = Checkpoint(tmp_path / "ck.jsonl", SETTINGS)
    part, batches = run(1)
    ck.save(part, [b.digest for b in batches])
    other = Checkpoint(tmp_path / "ck.jsonl", EvolutionSettings(nodes=6, population=8, seed=3))
    with pytest.raises(ConfigError):
        other.load()


def test_bad_settings():
    with pytest.raises(ConfigError):
        EvolutionSettings(nodes=7)
    with pytest.raises(ConfigError):
        EvolutionSettings(population=1)


def test_a_checkpoint_records_the_world_and_refuses_another(tmp_path):
    from kilobot_sim.config import ConfigError, load_profile
    from kilobot_sim.evolution import Checkpoint, Evolution, EvolutionSettings

    settings = EvolutionSettings(nodes=6, population=4, trials_per_individual=1, seed=2)
    world = load_profile("argos", trial_length_s=120.0).to_dict()
    path = tmp_path / "ck.jsonl"
    ev = Evolution(settings)
    ev.ask()
    ev.tell([10.0, 20.0, 30.0, 40.0], [1.0, 1.0, 1.0, 1.0])
    Checkpoint(path, settings, world=world).save(ev, ["d"])
    assert len(Checkpoint(path, settings, world=world).load()) == 1
    other = load_profile("argos", trial_length_s=600.0).to_dict()
    with pytest.raises(ConfigError, match="trial_length_s"):
        Checkpoint(path, settings, world=other).load()
    with pytest.raises(ConfigError, match="world"):
        Checkpoint(path, settings, world=load_profile("paper").to_dict()).load()


def test_a_generation_in_one_kernel_call_equals_each_genome_alone():
    """evaluate_locally runs every (genome, trial) pair at once; each genome's fitness equals
    its own simulation fitted by the lifelines-based fit."""
    from kilobot_controllers.boolean_network import BooleanNetwork
    from kilobot_controllers.specs import BNSpec
    from kilobot_sim.engine import simulate
    from kilobot_sim.survival import fit_records

    batch = Evolution(SETTINGS).ask()
    t_f, found = evaluate_locally(CFG, batch)
    for g, tf, fr in zip(batch.genomes, t_f, found):
        rec = simulate(CFG, BNSpec(BooleanNetwork.from_genome(g)), batch.seed, batch.trials,
                       batch.evaluation, batch.initial_states)
        fit = fit_records(rec, mle=False)
        assert fr == fit.fraction_found_
        assert tf == pytest.approx(fit.t_f_, rel=1e-12, nan_ok=True)


@pytest.mark.parametrize("damage", ["cut last line", "garbage at an offset", "truncated"])
def test_a_damaged_checkpoint_resumes_from_its_last_whole_generation(tmp_path, damage):
    """Before, any damaged line refused the whole checkpoint: every intact generation had to
    be computed again by hand (with a new path)."""
    whole, _ = run(4)
    path = tmp_path / "ck.jsonl"
    ck = Checkpoint(path, SETTINGS)
    part, batches = run(3)
    ck.save(part, [b.digest for b in batches])
    data = path.read_bytes()
    lines = data.split(b"\n")
    if damage == "cut last line":  # a crash mid-append: generation 2's line half written
        path.write_bytes(data[: len(data) - len(lines[-2]) // 2 - 1])
        kept = 2
    elif damage == "garbage at an offset":  # bytes of generation 1's line overwritten
        at = len(lines[0]) + 1 + len(lines[1]) + 10
        path.write_bytes(data[:at] + b"\xff\x00garbage\x00" + data[at + 11:])
        kept = 1
    else:  # the file cut at half its length
        path.write_bytes(data[: len(data) // 2])
        kept = sum(len(b"\n".join(lines[: i + 2])) < len(data) // 2 for i in range(3))
    done = ck.load()
    assert len(done) == kept and f"from the {kept} whole generation" in ck.note
    resumed = Evolution(SETTINGS)
    digests = resume(resumed, done)
    while resumed.generation < 4:
        batch = resumed.ask()
        resumed.tell(*evaluate_locally(CFG, batch))
        digests.append(batch.digest)
    ck.save(resumed, digests)
    assert [h["t_f"] for h in resumed.history] == [h["t_f"] for h in whole.history]
    assert np.array_equal(resumed.best_genome, whole.best_genome)
    assert len(Checkpoint(path, SETTINGS).load()) == 4  # and the file is whole again


def test_a_checkpoint_with_a_damaged_head_is_still_refused(tmp_path):
    path = tmp_path / "ck.jsonl"
    part, batches = run(1)
    Checkpoint(path, SETTINGS).save(part, [b.digest for b in batches])
    path.write_bytes(b"\xff" + path.read_bytes()[1:])
    with pytest.raises(ConfigError, match="checkpoint"):
        Checkpoint(path, SETTINGS).load()
