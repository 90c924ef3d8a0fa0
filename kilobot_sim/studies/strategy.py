"""A study's strategy as a value: its controller kind and parameters, named one way.

Every name a study stores, hashes into a shard or prints comes from `Strategy.name`, and the
store keeps the parameters as columns beside it, so nothing reads a name back. One reader does:
`Strategy.from_legacy_name`, for the rows of a store written before the parameters were columns
(the store calls it, and only for such rows).
"""
from __future__ import annotations

import dataclasses
import math

#: the kinds of strategy the studies evaluate
KINDS = ("lmcrw", "rbn", "ebn")

#: the store's and the export's parameter columns, in their order
COLUMNS = ("controller", "rho", "alpha", "nodes", "network_index", "run")


def network_seed(seed: int, n: int, m: int) -> int:
    """The seed of a study's m-th random network of n nodes (the GA runs' seeds use m >= 10 000)."""
    return seed * 1_000_003 + n * 1009 + m


@dataclasses.dataclass(frozen=True)
class Strategy:
    """One strategy of the studies: an LMCRW (rho, alpha), the m-th RBN of N nodes
    (`network_index`), or the best network of GA run `run` at N nodes (an EBN). The parameters
    are kept as given (an LMCRW grid value 0 stays 0, as its name and digest have always
    spelt it)."""

    kind: str
    rho: float | None = None
    alpha: float | None = None
    nodes: int | None = None
    network_index: int | None = None
    run: int | None = None

    def __post_init__(self):
        wanted = {"lmcrw": ("rho", "alpha"), "rbn": ("nodes", "network_index"),
                  "ebn": ("nodes", "run")}.get(self.kind)
        if wanted is None:
            raise ValueError(f"expected a strategy kind of {', '.join(KINDS)}, got {self.kind!r}")
        given = tuple(k for k in COLUMNS[1:] if getattr(self, k) is not None)
        if given != wanted:
            raise ValueError(f"expected {self.kind} parameters {', '.join(wanted)}, got "
                             f"{', '.join(given) or 'none'}")

    @classmethod
    def lmcrw(cls, rho: float, alpha: float) -> Strategy:
        return cls("lmcrw", rho=rho, alpha=alpha)

    @classmethod
    def rbn(cls, nodes: int, network_index: int) -> Strategy:
        return cls("rbn", nodes=nodes, network_index=network_index)

    @classmethod
    def ebn(cls, nodes: int, run: int) -> Strategy:
        return cls("ebn", nodes=nodes, run=run)

    @property
    def name(self) -> str:
        """'lmcrw(0.75,1.8)', 'rbn(N=20,m=3)', 'ebn(N=20,run=0)': what the store's strategy column
        holds and what a shard hashes."""
        if self.kind == "lmcrw":
            return f"lmcrw({self.rho},{self.alpha})"
        if self.kind == "rbn":
            return f"rbn(N={self.nodes},m={self.network_index})"
        return f"ebn(N={self.nodes},run={self.run})"

    @property
    def behaviour_key(self) -> str | None:
        """The name of a network's behaviour unit (`rbn/N=20/m=3`, `ebn/N=20/run=0`); None for an
        LMCRW, which has no network."""
        if self.kind == "rbn":
            return f"rbn/N={self.nodes}/m={self.network_index}"
        if self.kind == "ebn":
            return f"ebn/N={self.nodes}/run={self.run}"
        return None

    def controller(self, seed: int | None = None, genome=None, cfg=None) -> dict:
        """The controller request the engine builds this strategy's spec from: an RBN's network
        is made from the study's `seed`, an EBN is its evolved `genome` (decoded as `cfg`
        says)."""
        if self.kind == "lmcrw":
            return {"name": "lmcrw", "rho": self.rho, "alpha": self.alpha}
        if self.kind == "rbn":
            return {"name": "rbn", "nodes": self.nodes,
                    "network_seed": network_seed(seed, self.nodes, self.network_index)}
        from kilobot_sim.evolution import genome_controller

        return genome_controller(genome, cfg)

    def columns(self) -> dict:
        """The parameters as the store's and the export's columns (None where they do not apply)."""
        return {"controller": self.kind, **{k: getattr(self, k) for k in COLUMNS[1:]}}

    @classmethod
    def from_columns(cls, values: dict) -> Strategy:
        return cls(values["controller"], **{k: values[k] for k in COLUMNS[1:]
                                            if values.get(k) is not None})

    @classmethod
    def from_legacy_name(cls, name: str) -> Strategy:
        """The strategy a name of a store written before the parameters were columns stands for
        (`lmcrw(0.75,1.8)`, `rbn(N=20,m=3)`, `ebn(N=20,run=0)`): the one place a name is read.
        Its parameters come back with the types the name was made from (a grid value written
        `0` is the integer 0, as it was), so `.name` gives the name back exactly; ValueError
        for anything else."""
        kind, sep, rest = name.partition("(")
        if not sep or not rest.endswith(")") or kind not in KINDS:
            raise ValueError(f"expected a strategy name such as lmcrw(0.75,1.8), rbn(N=20,m=3) "
                             f"or ebn(N=20,run=0), got {name!r}")
        parts = rest[:-1].split(",")
        if kind == "lmcrw":
            rho, alpha = (_number(p) for p in parts)
            out = cls.lmcrw(rho, alpha)
        else:
            fields = dict(p.split("=", 1) for p in parts)
            second = "m" if kind == "rbn" else "run"
            if set(fields) != {"N", second}:
                raise ValueError(f"expected {kind}(N=...,{second}=...), got {name!r}")
            out = cls(kind, nodes=int(fields["N"]), **{
                "network_index" if kind == "rbn" else "run": int(fields[second])})
        if out.name != name:
            raise ValueError(f"expected a strategy name as the studies write it, got {name!r}")
        return out


def _number(text: str):
    """An int for '0', a float for '0.0' or '1.8' (as Python wrote the value)."""
    value = float(text) if any(c in text for c in ".eEn") else int(text)
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"expected a finite number, got {text!r}")
    return value
