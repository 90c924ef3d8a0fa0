"""Boolean networks: connection and gate matrices, genomes, random generation, JSON files, chaos."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from kilobot_controllers.kernels import bn_decode, bn_step
from kilobot_controllers.base import kernel
from kilobot_controllers.base import ConfigError, check_int

MAX_NODES = 60  # the straight duration 2^(N/2) - 1 must fit an int64 with room to spare
FORMAT = "kilobot-boolean-network/1"


def check_nodes(n_nodes, key: str = "nodes") -> int:
    allowed = f"an even integer between 2 and {MAX_NODES}"
    n = check_int(key, n_nodes, 2, MAX_NODES, allowed)
    if n % 2:
        raise ConfigError(key, n, allowed)
    return n


def genome_length(n_nodes: int) -> int:
    """N^2 connection genes, then N(N-1) gate genes."""
    return n_nodes * n_nodes + n_nodes * (n_nodes - 1)


def nodes_for_genome_length(length: int) -> int:
    """Invert genome_length; raise if no even N fits."""
    n = int(round((1 + np.sqrt(1 + 8 * length)) / 4))
    for cand in (n - 1, n, n + 1):
        if cand >= 2 and cand % 2 == 0 and genome_length(cand) == length:
            return check_nodes(cand)
    raise ConfigError("genome", f"length {length}",
                      "a length N^2 + N(N-1) for an even N >= 2 (e.g. 780 for N = 20)")


@dataclasses.dataclass(frozen=True, eq=False)
class BooleanNetwork:
    """N nodes; C[i, j] in {0 none, 1 input j, 2 input NOT j}; G[i, m] in {0 AND, 1 OR, 2 XOR}."""

    connections: np.ndarray  # (N, N) int8
    gates: np.ndarray  # (N, N-1) int8
    left_fold: bool = False
    #: (robots, N) uint8: every robot's fixed initial state (from an authors' file), or None
    #: for states drawn per robot and trial
    initial_states: np.ndarray | None = None

    def __post_init__(self):
        c = np.asarray(self.connections)
        g = np.asarray(self.gates)
        if c.ndim != 2 or c.shape[0] != c.shape[1]:
            raise ConfigError("connections", f"shape {c.shape}", "a square N x N matrix")
        n = check_nodes(c.shape[0], key="nodes")
        if g.shape != (n, n - 1):
            raise ConfigError("gates", f"shape {g.shape}", f"an N x (N-1) matrix, here {n} x {n - 1}")
        for key, m in (("connections", c), ("gates", g)):
            if not np.issubdtype(m.dtype, np.integer) and not np.all(np.mod(m, 1) == 0):
                raise ConfigError(key, "non-integer entries", "integers 0, 1 or 2")
            bad = (m < 0) | (m > 2)
            if bad.any():
                raise ConfigError(key, int(m[bad][0]), "integers 0, 1 or 2")
        object.__setattr__(self, "connections", c.astype(np.int8))
        object.__setattr__(self, "gates", g.astype(np.int8))
        object.__setattr__(self, "left_fold", bool(self.left_fold))
        if self.initial_states is not None:
            st = np.asarray(self.initial_states)
            if st.ndim != 2 or st.shape[1] != n or st.shape[0] < 1:
                raise ConfigError("initial_states", f"shape {st.shape}",
                                  f"one row of {n} states per robot")
            if ((st != 0) & (st != 1)).any():
                raise ConfigError("initial_states", "entries other than 0 and 1", "0 or 1")
            object.__setattr__(self, "initial_states", st.astype(np.uint8))

    @property
    def n_nodes(self) -> int:
        return self.connections.shape[0]

    # ---- genome ---------------------------------------------------------------------------------
    @classmethod
    def from_genome(cls, genome, left_fold: bool = False, hankel: bool = False) -> "BooleanNetwork":
        """C first, row-major, then G, row-major. hankel=True decodes as the authors' code did
        (compat original-code, on purpose only): C[i][j] = genes[i + j] and
        G[i][m] = genes[N^2 + i + m], so only 2N - 1 + 2N - 2 of the genes matter."""
        genes = np.asarray(genome)
        if genes.ndim != 1:
            raise ConfigError("genome", f"shape {genes.shape}", "a flat vector of genes")
        if genes.size and not np.all(np.mod(genes, 1) == 0):
            raise ConfigError("genome", "non-integer genes", "integers 0, 1 or 2")
        bad = (genes < 0) | (genes > 2)
        if bad.any():
            raise ConfigError("genome", int(genes[bad][0]), "genes 0, 1 or 2")
        n = nodes_for_genome_length(genes.size)
        if hankel:
            i = np.arange(n)[:, None]
            c = genes[i + np.arange(n)[None, :]]
            g = genes[n * n + i + np.arange(n - 1)[None, :]]
            return cls(c, g, left_fold)
        c = genes[: n * n].reshape(n, n)
        g = genes[n * n:].reshape(n, n - 1)
        return cls(c, g, left_fold)

    def replace(self, **changes) -> "BooleanNetwork":
        return dataclasses.replace(self, **changes)

    def to_genome(self) -> np.ndarray:
        return np.concatenate([self.connections.ravel(), self.gates.ravel()]).astype(np.int8)

    # ---- random networks ------------------------------------------------------------------------
    @classmethod
    def random(cls, n_nodes: int, seed: int, left_fold: bool = False) -> "BooleanNetwork":
        """RBN: every entry of C and G uniform in {0, 1, 2}, from `seed`."""
        n = check_nodes(n_nodes)
        rng = np.random.default_rng(seed)
        return cls(rng.integers(0, 3, (n, n)), rng.integers(0, 3, (n, n - 1)), left_fold)

    # ---- files ----------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {
            "format": FORMAT,
            "nodes": self.n_nodes,
            "reduction": "left_fold" if self.left_fold else "pairwise",
            "connections": self.connections.tolist(),
            "gates": self.gates.tolist(),
            "legend": {"connections": "0 none, 1 input j, 2 input NOT j",
                       "gates": "0 AND, 1 OR, 2 XOR"},
            **({} if self.initial_states is None
               else {"initial_states": self.initial_states.tolist()}),
        }

    #: the keys of a network file (to_dict's); any other is refused by name
    FILE_KEYS = ("format", "nodes", "reduction", "connections", "gates", "legend",
                 "initial_states")

    @classmethod
    def from_dict(cls, data: dict, source: str = "the network file") -> "BooleanNetwork":
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ConfigError("network", data.get("format") if isinstance(data, dict) else data,
                              f"a network file with format {FORMAT!r}")
        unknown = sorted(str(k) for k in data if k not in cls.FILE_KEYS)
        if unknown:
            from kilobot_controllers.base import did_you_mean

            raise ConfigError(unknown[0], f"in {source}", "a key of a network file"
                              + did_you_mean(unknown[0], cls.FILE_KEYS) + ": "
                              + ", ".join(cls.FILE_KEYS))
        reduction = data.get("reduction", "pairwise")
        if reduction not in ("pairwise", "left_fold"):
            raise ConfigError("reduction", reduction, "pairwise or left_fold")
        for key in ("connections", "gates"):
            if key not in data:
                raise ConfigError(key, None, "present in the network file")
        try:
            c = np.array(data["connections"], dtype=float)
            g = np.array(data["gates"], dtype=float).reshape(len(data["gates"]), -1)
        except (TypeError, ValueError):
            raise ConfigError("connections", "ragged or non-numeric", "integer matrices") from None
        states = data.get("initial_states")
        if states is not None:
            try:
                states = np.array(states, dtype=float)
            except (TypeError, ValueError):
                raise ConfigError("initial_states", "ragged or non-numeric", "rows of 0 and 1") from None
        net = cls(c, g, reduction == "left_fold", states)
        nodes = data.get("nodes", net.n_nodes)
        if isinstance(nodes, bool) or nodes != net.n_nodes:
            raise ConfigError("nodes", nodes, f"the size of the matrices in {source} "
                              f"({net.n_nodes} x {net.n_nodes} connections)")
        return net

    def save(self, path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1) + "\n")

    @classmethod
    def load(cls, path, left_fold: bool | None = None) -> "BooleanNetwork":
        """Read a network file; left_fold, if given, replaces the file's reduction."""
        net = cls._load(path)
        if left_fold is None or left_fold == net.left_fold:
            return net
        return net.replace(left_fold=left_fold)

    @classmethod
    def _load(cls, path) -> "BooleanNetwork":
        p = Path(path)
        if not p.is_file():
            raise ConfigError("network", str(path), "an existing network JSON file")
        try:
            data = json.loads(p.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError("network", str(path), f"valid JSON ({exc.msg if hasattr(exc, 'msg') else exc})") from None
        return cls.from_dict(data, source=str(path))

    # ---- the authors' text format (parameters_rbn.txt) -----------------------------------------
    @classmethod
    def from_authors_text(cls, text: str, source: str = "network", min_robots: int = 1,
                          left_fold: bool = False) -> "BooleanNetwork":
        """N; N rows of N connection digits; N rows of N-1 gate digits; then one initial-state
        row of N binary digits per robot. Digits without separators, one row a line."""
        lines = [ln.strip() for ln in text.splitlines()]
        while lines and not lines[-1]:
            lines.pop()
        if not lines or not lines[0].isdigit():
            raise ConfigError(source, lines[0] if lines else "an empty file",
                              "a first line giving the number of nodes N")
        n = check_nodes(int(lines[0]), key=f"{source} line 1 (N)")

        def rows(start, count, width, digits, what):
            out = []
            for r in range(count):
                no = start + r
                if no >= len(lines):
                    raise ConfigError(source, f"{len(lines)} lines",
                                      f"at least {no + 1} lines: {what} row {r + 1} is missing")
                row = lines[no]
                if len(row) != width:
                    raise ConfigError(f"{source} line {no + 1}", row,
                                      f"a {what} row of exactly {width} digits")
                bad = [ch for ch in row if ch not in digits]
                if bad:
                    raise ConfigError(f"{source} line {no + 1}", row,
                                      f"{what} digits {', '.join(digits)} only (found {bad[0]!r})")
                out.append([int(ch) for ch in row])
            return np.array(out, np.int64).reshape(count, width)

        c = rows(1, n, n, "012", "connection")
        g = rows(1 + n, n, n - 1, "012", "gate")
        n_states = len(lines) - (1 + 2 * n)
        if n_states < min_robots:
            raise ConfigError(source, f"{max(n_states, 0)} initial-state lines",
                              f"at least {min_robots} (one per robot)")
        states = rows(1 + 2 * n, n_states, n, "01", "initial-state")
        return cls(c, g, left_fold, states)

    def to_authors_text(self) -> str:
        """The authors' format; initial-state lines only if the network carries them."""
        out = [str(self.n_nodes)]
        out += ["".join(map(str, row)) for row in self.connections.tolist()]
        out += ["".join(map(str, row)) for row in self.gates.tolist()]
        if self.initial_states is not None:
            out += ["".join(map(str, row)) for row in self.initial_states.tolist()]
        return "\n".join(out) + "\n"

    # ---- compiled form --------------------------------------------------------------------------
    def compiled(self):
        """Arrays for the kernels: (inputs, neg, k, gates, left_fold)."""
        n = self.n_nodes
        inputs = np.zeros((n, n), np.int32)
        neg = np.zeros((n, n), np.uint8)
        k = np.zeros(n, np.int32)
        for i in range(n):
            js = np.nonzero(self.connections[i])[0]
            k[i] = js.size
            inputs[i, : js.size] = js
            neg[i, : js.size] = self.connections[i, js] == 2
        return inputs, neg, k, self.gates.copy(), self.left_fold

    def step(self, state) -> np.ndarray:
        """One synchronous update (a convenience over the kernel)."""
        s = np.asarray(state, dtype=np.uint8)
        out = np.empty_like(s)
        inputs, neg, k, gates, lf = self.compiled()
        bn_step(s, out, inputs, neg, k, gates, lf, np.zeros(2 * self.n_nodes, np.uint8))
        return out

    def decode(self, state) -> tuple[float, int]:
        theta, d = bn_decode(np.asarray(state, dtype=np.uint8))
        return float(theta), int(d)


@dataclasses.dataclass(frozen=True)
class ChaosMeasure:
    """Sensitivity to a one-bit perturbation (Delta) and the mean straight duration (D-bar)."""

    delta: float
    hamming: float
    mean_straight_kilo_ticks: float
    samples: int
    steps: int


@kernel()
def _chaos_kernel(inputs, neg, k, gates, left_fold, starts, flips, steps):
    samples, n = starts.shape
    scratch = np.zeros(2 * n, np.uint8)
    a = np.empty(n, np.uint8)
    b = np.empty(n, np.uint8)
    tmp = np.empty(n, np.uint8)
    hamming = 0.0
    straight_sum = 0.0
    for s in range(samples):
        a[:] = starts[s]
        b[:] = starts[s]
        b[flips[s]] ^= 1
        for _ in range(steps):
            straight_sum += bn_decode(a)[1]
            bn_step(a, tmp, inputs, neg, k, gates, left_fold, scratch)
            a[:] = tmp
            bn_step(b, tmp, inputs, neg, k, gates, left_fold, scratch)
            b[:] = tmp
        diff = 0
        for i in range(n):
            diff += a[i] != b[i]
        hamming += diff / n
    return hamming / samples, straight_sum / (samples * steps)


def chaos_measure(network: BooleanNetwork, seed: int = 0, samples: int = 100,
                  steps: int = 10_000) -> ChaosMeasure:
    """Delta = H(A', B') - 1/N over `samples` random states and their one-bit twins.

    D-bar is the mean decoded straight duration (kilo-ticks) along the unperturbed trajectories.
    """
    n = network.n_nodes
    rng = np.random.default_rng(seed)
    starts = rng.integers(0, 2, (samples, n)).astype(np.uint8)
    flips = rng.integers(0, n, samples)
    inputs, neg, k, gates, lf = network.compiled()
    h, d_bar = _chaos_kernel(inputs, neg, k, gates, lf, starts, flips, steps)
    return ChaosMeasure(delta=h - 1.0 / n, hamming=h, mean_straight_kilo_ticks=d_bar,
                        samples=samples, steps=steps)
