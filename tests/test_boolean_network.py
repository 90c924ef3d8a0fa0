"""Boolean networks: hand-computed updates and decoding, genomes, files, RBNs, chaos."""
import json

import numpy as np
import pytest

from kilobot_controllers.boolean_network import (BooleanNetwork, chaos_measure, genome_length,
                                                 nodes_for_genome_length)
from kilobot_sim.config import ConfigError

AND, OR, XOR = 0, 1, 2


def six_node_network(left_fold=False):
    """K = 0, 1, 3, 4, 2, 1 for nodes 0..5.

    s2' = s3 XOR (s0 AND NOT s1)                 K = 3: (a o b) o c
    s3' = (s1 OR s2) XOR ((NOT s4) AND s5)       K = 4: (a o b) o (c o d)
    s4' = s3 XOR s5                              K = 2
    nodes 0, 1 and 5 have K <= 1 and keep their state.
    """
    c = np.zeros((6, 6), int)
    c[1, 0] = 1                      # K = 1
    c[2, [0, 1, 3]] = [1, 2, 1]      # s0, NOT s1, s3
    c[3, [1, 2, 4, 5]] = [1, 1, 2, 1]  # s1, s2, NOT s4, s5
    c[4, [3, 5]] = [1, 1]
    c[5, 5] = 2                      # K = 1 (NOT itself), still frozen
    g = np.zeros((6, 5), int)
    g[2, :2] = [AND, XOR]
    g[3, :3] = [OR, AND, XOR]
    g[4, 0] = XOR
    return BooleanNetwork(c, g, left_fold)


def test_hand_computed_steps():
    net = six_node_network()
    state = np.array([1, 0, 1, 1, 0, 1], np.uint8)
    expected = [[1, 0, 0, 0, 0, 1], [1, 0, 1, 1, 1, 1], [1, 0, 0, 1, 0, 1], [1, 0, 0, 1, 0, 1]]
    for want in expected:
        state = net.step(state)
        assert state.tolist() == want


def test_left_fold_differs_where_it_should():
    state = np.array([0, 1, 0, 0, 1, 0], np.uint8)  # s1|s2 = 1, NOT s4 = 0, s5 = 0
    assert six_node_network(False).step(state)[3] == 1  # 1 XOR (0 AND 0)
    assert six_node_network(True).step(state)[3] == 0   # (1 AND 0) XOR 0


def test_decoding():
    net = six_node_network()
    # a = s0 + 2 s1 + 4 s2, theta = pi (a - 3) / 3; straight = s3 + 2 s4 + 4 s5
    theta, d = net.decode([1, 0, 1, 1, 0, 1])
    assert theta == pytest.approx(2 * np.pi / 3) and d == 5
    theta, d = net.decode([1, 0, 0, 0, 0, 1])
    assert theta == pytest.approx(-2 * np.pi / 3) and d == 4
    theta, d = net.decode([0, 0, 0, 1, 1, 1])
    assert theta == pytest.approx(-np.pi) and d == 7


def test_genome_roundtrip_is_row_major_not_hankel():
    n = 6
    genome = np.random.default_rng(0).integers(0, 3, genome_length(n))
    net = BooleanNetwork.from_genome(genome)
    assert net.connections[1, 2] == genome[1 * n + 2]
    assert net.gates[2, 3] == genome[n * n + 2 * (n - 1) + 3]
    assert np.array_equal(net.to_genome(), genome)
    assert nodes_for_genome_length(780) == 20


def test_compat_hankel_decoding_reads_genes_i_plus_j():
    """The authors' decoding (on purpose only): C[i][j] = genes[i + j], G[i][m] = genes[N^2 + i + m]."""
    from kilobot_controllers.specs import spec_from_dict

    n = 6
    genome = np.random.default_rng(1).integers(0, 3, genome_length(n))
    net = BooleanNetwork.from_genome(genome, hankel=True)
    assert net.connections[1, 2] == genome[3] and net.connections[5, 5] == genome[10]
    assert net.gates[2, 3] == genome[n * n + 5]
    assert np.array_equal(net.connections, net.connections.T)  # constant anti-diagonals
    # the genes past index 2N - 2 of C (and past N^2 + 2N - 3 of G) do nothing
    changed = genome.copy()
    changed[2 * n: n * n] = (changed[2 * n: n * n] + 1) % 3
    changed[n * n + 2 * n - 2:] = (changed[n * n + 2 * n - 2:] + 1) % 3
    again = BooleanNetwork.from_genome(changed, hankel=True)
    assert np.array_equal(again.connections, net.connections)
    assert np.array_equal(again.gates, net.gates)
    spec = spec_from_dict({"name": "bn", "genome": genome.tolist(), "decoding": "hankel"})
    assert np.array_equal(spec.network.connections, net.connections)
    with pytest.raises(ConfigError):
        spec_from_dict({"name": "bn", "genome": genome.tolist(), "decoding": "diagonal"})


@pytest.mark.parametrize("genome, key", [
    (np.zeros(10, int), "genome"),          # no even N has length 10
    (np.full(66, 3), "genome"),             # value out of {0,1,2}
    (np.full(66, 0.5), "genome"),           # not integers
    (np.zeros(genome_length(5), int), "genome"),  # odd N = 5 has length 45: not allowed
])
def test_bad_genomes(genome, key):
    with pytest.raises(ConfigError) as err:
        BooleanNetwork.from_genome(genome)
    assert err.value.key == key


def test_odd_or_tiny_networks_refused():
    with pytest.raises(ConfigError):
        BooleanNetwork.random(7, 0)
    with pytest.raises(ConfigError):
        BooleanNetwork.random(0, 0)


def test_json_roundtrip(tmp_path):
    net = BooleanNetwork.random(20, 5, left_fold=True)
    path = tmp_path / "net.json"
    net.save(path)
    back = BooleanNetwork.load(path)
    assert np.array_equal(back.to_genome(), net.to_genome()) and back.left_fold
    data = json.loads(path.read_text())
    assert data["nodes"] == 20 and data["reduction"] == "left_fold"


def test_rbn_is_seeded_and_uniform():
    a, b = BooleanNetwork.random(30, 11), BooleanNetwork.random(30, 11)
    assert np.array_equal(a.to_genome(), b.to_genome())
    assert not np.array_equal(a.to_genome(), BooleanNetwork.random(30, 12).to_genome())
    counts = np.bincount(a.to_genome(), minlength=3) / genome_length(30)
    assert np.allclose(counts, 1 / 3, atol=0.04)
    # mean in-degree 2N/3
    assert (a.connections > 0).sum(axis=1).mean() == pytest.approx(20, abs=2.5)


def test_chaos_of_frozen_and_parity_networks():
    n = 8
    frozen = BooleanNetwork(np.zeros((n, n), int), np.zeros((n, n - 1), int))
    m = chaos_measure(frozen, seed=1, samples=50, steps=100)
    assert m.hamming == pytest.approx(1 / n) and m.delta == pytest.approx(0.0)
    # node i = XOR of all other nodes: over GF(2) a flip of bit b becomes "all bits but b"
    # after one step and "bit b" after two, whatever the state and b.
    parity = BooleanNetwork(np.ones((n, n), int) - np.eye(n, dtype=int), np.full((n, n - 1), XOR))
    odd = chaos_measure(parity, seed=1, samples=50, steps=101)
    assert odd.hamming == pytest.approx(7 / 8) and odd.delta == pytest.approx(6 / 8)
    even = chaos_measure(parity, seed=1, samples=50, steps=100)
    assert even.delta == pytest.approx(0.0)


# ---- the authors' text format (parameters_rbn.txt) ----------------------------------------------
AUTHORS_4 = "4\n0120\n2001\n0000\n1110\n012\n210\n000\n222\n0101\n1111\n0000\n"


def test_authors_format_reads_matrices_and_fixed_states():
    net = BooleanNetwork.from_authors_text(AUTHORS_4, min_robots=3)
    assert net.connections.tolist() == [[0, 1, 2, 0], [2, 0, 0, 1], [0, 0, 0, 0], [1, 1, 1, 0]]
    assert net.gates.tolist() == [[0, 1, 2], [2, 1, 0], [0, 0, 0], [2, 2, 2]]
    assert net.initial_states.tolist() == [[0, 1, 0, 1], [1, 1, 1, 1], [0, 0, 0, 0]]
    assert net.to_authors_text() == AUTHORS_4
    again = BooleanNetwork.from_dict(json.loads(json.dumps(net.to_dict())))
    assert np.array_equal(again.initial_states, net.initial_states)
    assert BooleanNetwork.random(4, 1).to_dict().get("initial_states") is None


@pytest.mark.parametrize("text, where, what", [
    ("4\n012\n2001\n0000\n1110\n012\n210\n000\n222\n0101\n", "line 2", "exactly 4 digits"),
    ("4\n0120\n2001\n0000\n1110\n012\n210\n0030\n222\n0101\n", "line 8", "exactly 3 digits"),
    ("4\n0130\n2001\n0000\n1110\n012\n210\n000\n222\n0101\n", "line 2", "0, 1, 2 only"),
    ("4\n0120\n2001\n0000\n1110\n012\n210\n000\n222\n0201\n0000\n", "line 10", "0, 1 only"),
    ("4\n0120\n2001\n0000\n1110\n012\n210\n000\n222\n0101\n", "", "at least 2"),
    ("4\n0120\n2001\n", "", "row 3 is missing"),
    ("five\n", "", "number of nodes"),
])
def test_bad_authors_files_get_one_line(text, where, what):
    with pytest.raises(ConfigError) as err:
        BooleanNetwork.from_authors_text(text, source="p.txt", min_robots=2)
    message = str(err.value)
    assert "\n" not in message and "p.txt" in message and where in message and what in message
