"""The results store: one SQLite row per unit of work (one evaluation of one strategy).

Each unit keeps its full config, seed and code version, and is written as soon as it finishes
(a batch of units in one transaction), so an interrupted study loses at most the units in flight
and a re-run skips what is done. SQLite's WAL mode with a busy timeout lets several workers write at once safely.
"""
from __future__ import annotations

import contextlib
import json
import sqlite3
import time
from pathlib import Path

from kilobot_sim.studies.strategy import COLUMNS as STRATEGY_COLUMNS, Strategy

SCHEMA_VERSION = 1

#: a unit row's columns, in the table's order: the strategy's parameters (untyped, so a grid
#: value reads back as the int or float it was) were added after the rest, so a store written
#: before them gains them empty and its rows keep only their name (Strategy.from_legacy_name)
UNIT_COLUMNS = ("key", "study", "strategy", "evaluation", "seed", "t_f", "lambda", "k",
                "fraction_found", "result", "config", "code_version", "finished") + STRATEGY_COLUMNS
_INSERT = (f"INTO units ({', '.join(UNIT_COLUMNS)}) VALUES "
           f"({', '.join('?' * len(UNIT_COLUMNS))})")

_DDL = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS units (
    key TEXT PRIMARY KEY,
    study TEXT NOT NULL,
    strategy TEXT NOT NULL,
    evaluation INTEGER NOT NULL,
    seed INTEGER NOT NULL,
    t_f REAL, lambda REAL, k REAL, fraction_found REAL,
    result TEXT NOT NULL,
    config TEXT NOT NULL,
    code_version TEXT NOT NULL,
    finished REAL NOT NULL,
    controller, rho, alpha, nodes, network_index, run
);
CREATE INDEX IF NOT EXISTS units_study ON units (study, strategy);
"""


class ResultsStore:
    def __init__(self, path: Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.db = sqlite3.connect(self.path, timeout=60.0, isolation_level=None)
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("PRAGMA busy_timeout=60000")
        self.db.executescript(_DDL)
        self._add_strategy_columns()
        self.db.execute("INSERT OR IGNORE INTO meta VALUES ('schema_version', ?)",
                        (str(SCHEMA_VERSION),))

    def _add_strategy_columns(self) -> None:
        """A store written before the strategy columns gains them (its rows stay as they are)."""
        have = {row[1] for row in self.db.execute("PRAGMA table_info(units)")}
        for column in STRATEGY_COLUMNS:
            if column not in have:
                try:
                    self.db.execute(f"ALTER TABLE units ADD COLUMN {column}")
                except sqlite3.OperationalError as exc:  # another writer added it first
                    if "duplicate column" not in str(exc):
                        raise

    # ---- identity of the study folder ----------------------------------------------------------
    def meta(self, key: str):
        row = self.db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return None if row is None else json.loads(row[0])

    def claim(self, key: str, value) -> bool:
        """Record value under key if absent; True if what is recorded equals value (as JSON
        values: 120 and 120.0 are equal)."""
        text = json.dumps(value, sort_keys=True)
        self.db.execute("INSERT OR IGNORE INTO meta VALUES (?, ?)", (key, text))
        stored = self.db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()[0]
        return json.loads(stored) == json.loads(text)

    # ---- units ---------------------------------------------------------------------------------
    def done_keys(self, study: str | None = None) -> set[str]:
        q = "SELECT key FROM units" + (" WHERE study = ?" if study else "")
        return {r[0] for r in self.db.execute(q, (study,) if study else ())}

    @contextlib.contextmanager
    def transaction(self):
        """One transaction for many puts (a batch of units is stored at once, or not at all)."""
        if self.db.in_transaction:
            yield
            return
        self.db.execute("BEGIN IMMEDIATE")
        try:
            yield
        except BaseException:
            self.db.execute("ROLLBACK")
            raise
        self.db.execute("COMMIT")

    def put(self, key: str, study: str, strategy: Strategy, evaluation: int, seed: int,
            fit: dict, result: dict, config: dict, code_version: str) -> None:
        """Store a unit of `strategy`: its name (a behaviour unit's: the network's
        behaviour_key) and its parameters as columns."""
        name = strategy.behaviour_key if study == "behaviour" else strategy.name
        self.db.execute(
            "INSERT OR REPLACE " + _INSERT,
            (key, study, name, evaluation, seed, fit.get("t_f"), fit.get("lambda"),
             fit.get("k"), fit.get("fraction_found"), json.dumps(result),
             json.dumps(config, sort_keys=True), code_version, time.time(),
             *strategy.columns().values()))

    def units(self, study: str, strategy: str | None = None) -> list[dict]:
        """The units of a study (of one strategy, by name): key, strategy (the name),
        parameters (the Strategy; None for a behaviour unit stored before the columns),
        evaluation, seed, the fit's columns and the result."""
        cols = ("key", "strategy", "evaluation", "seed", "t_f", "lambda", "k", "fraction_found",
                "result") + STRATEGY_COLUMNS
        q = f"SELECT {', '.join(cols)} FROM units WHERE study = ?"
        args = [study]
        if strategy is not None:
            q += " AND strategy = ?"
            args.append(strategy)
        q += " ORDER BY strategy, evaluation"
        out = []
        for row in self.db.execute(q, args):
            d = dict(zip(cols, row))
            d["result"] = json.loads(d["result"])
            d["parameters"] = _parameters(study, d["strategy"],
                                          {k: d.pop(k) for k in STRATEGY_COLUMNS})
            out.append(d)
        return out

    def config(self, key: str) -> str:
        """A unit's stored request (JSON text)."""
        return self.db.execute("SELECT config FROM units WHERE key = ?", (key,)).fetchone()[0]

    def set_result(self, key: str, result: dict) -> None:
        """Replace a unit's result (to add what is derived from it, e.g. fits of old units)."""
        self.db.execute("UPDATE units SET result = ? WHERE key = ?", (json.dumps(result), key))

    def counts(self) -> dict[str, int]:
        return dict(self.db.execute("SELECT study, COUNT(*) FROM units GROUP BY study").fetchall())

    def close(self) -> None:
        self.db.close()


def _parameters(study: str, name: str, columns: dict) -> Strategy | None:
    if columns["controller"] is not None:
        return Strategy.from_columns(columns)
    # a row stored before the strategy columns: its name says it (a behaviour unit's name is
    # its network's behaviour_key, which the studies never needed read back)
    return None if study == "behaviour" else Strategy.from_legacy_name(name)


def merge_stores(sources: list[Path], into: Path) -> dict:
    """See _merge_stores; a folder made for the merge goes again if it fails (a full disk)."""
    from kilobot_sim.runs import removed_if_failed

    try:
        with removed_if_failed(Path(into), (OSError, sqlite3.Error)):
            return _merge_stores(sources, into)
    except sqlite3.OperationalError as exc:
        raise OSError(None, str(exc), str(Path(into) / "results.sqlite")) from None


def _merge_stores(sources: list[Path], into: Path) -> dict:
    """Copy every unit of the source folders' stores (and their GA checkpoints) into `into`,
    after checking that every store was made with the same settings (a shard's or a whole
    run's). A unit already there is kept (its key names everything that makes its numbers).
    Returns the number of units added per study. Raises ConfigError naming what differs."""
    from kilobot_sim.config import ConfigError

    from kilobot_sim.runs import atomic_write_text, check_creatable

    into = Path(into)
    check_creatable("into", into)
    stores, settings = [], None
    for src in sources:
        path = Path(src) / "results.sqlite"
        if not path.is_file():
            raise ConfigError("merge", str(src), "a results folder (it holds no results.sqlite)")
        if Path(src).resolve() == into.resolve():
            raise ConfigError("into", str(into), "a folder that is not one of the sources")
        try:
            st = ResultsStore(path)
            these = st.meta("settings")
        except sqlite3.DatabaseError:
            raise ConfigError("merge", str(src), "a readable results store") from None
        if these is None:
            raise ConfigError("merge", str(src), "a results store with settings (it has none)")
        if settings is not None and these != settings:
            differs = settings_differ(settings, these) or ["its settings"]
            raise ConfigError("merge", str(src), "a store made with the same settings as "
                              f"{sources[0]} (it differs in {', '.join(differs)})")
        settings = these
        stores.append(st)
    # checkpoints: the same GA run in two sources must be the same file
    checkpoints = {}
    for src in sources:
        for ck in sorted((Path(src) / "evolve").glob("*.jsonl")):
            text = ck.read_text()
            if checkpoints.setdefault(ck.name, text) != text:
                raise ConfigError("merge", str(ck), "one GA run per name across the sources "
                                  "(two sources hold different runs of it)")
    target = ResultsStore(into / "results.sqlite")
    if not target.claim("settings", settings):
        raise ConfigError("into", str(into), "a new folder or one made with the same settings as "
                          "the sources")
    if target.meta("shard") is not None:
        raise ConfigError("into", str(into), "a folder that is not one shard's")
    for name, text in checkpoints.items():
        dest = into / "evolve" / name
        if dest.is_file() and dest.read_text() != text:
            raise ConfigError("into", str(dest), "no other GA run of this name")
    added: dict[str, int] = {}
    with target.transaction():
        for st in stores:
            for row in st.db.execute(f"SELECT {', '.join(UNIT_COLUMNS)} FROM units"):
                cur = target.db.execute("INSERT OR IGNORE " + _INSERT, row)
                if cur.rowcount:
                    added[row[1]] = added.get(row[1], 0) + 1
    for name, text in checkpoints.items():
        atomic_write_text(into / "evolve" / name, text)
    for st in stores:
        st.close()
    target.close()
    return added


def store_is_sound(path: Path) -> bool:
    """Whether SQLite reads the whole store (its quick check passes)."""
    try:
        con = sqlite3.connect(f"file:{Path(path)}?mode=ro", uri=True, timeout=60.0)
        try:
            return con.execute("PRAGMA quick_check").fetchone()[0] == "ok"
        finally:
            con.close()
    except sqlite3.DatabaseError:
        return False


_UNIT_TYPES = (str, str, str, int, int, None, None, None, None, str, str, str, float) + (
    None,) * len(STRATEGY_COLUMNS)


def repair_store(path: Path, intact=lambda key, config: True) -> tuple[int, Path]:
    """Rebuild a damaged store from what can still be read of it: its settings and every unit
    whose stored result and request read back whole (and, by `intact(key, config)`, whose key
    names the request stored with it). The damaged file is kept beside it as
    results.sqlite.damaged (its WAL too). Returns (units kept, where the damaged file is).
    Raises ConfigError when not even the store's settings can be read."""
    import os

    from kilobot_sim.config import ConfigError
    from kilobot_sim.studies.salvage import readable_rows

    path = Path(path)
    try:
        rows = readable_rows(path)
    except (OSError, ValueError):
        rows = []
    meta, units = {}, {}
    for _rowid, values in rows:
        if len(values) == 2 and all(isinstance(v, str) for v in values):
            try:
                meta.setdefault(values[0], json.loads(values[1]))
            except (ValueError, RecursionError):
                pass
        elif len(values) in (13, len(UNIT_COLUMNS)) and all(
                t is None or isinstance(v, t) for v, t in zip(values, _UNIT_TYPES)):
            key, study, strategy, evaluation, seed = values[:5]
            try:
                result, config = json.loads(values[9]), json.loads(values[10])
            except (ValueError, RecursionError):
                continue
            if not (isinstance(result, dict) and isinstance(config, dict)
                    and key.split("/", 1)[0] == study and intact(key, config)):
                continue
            if study != "behaviour" and (config.get("seed") != seed
                                         or config.get("evaluation") != evaluation):
                continue
            old = units.get(key)
            if old is None or len(result) >= len(old[5]):
                # a row written before the strategy columns has none (the store reads its name)
                columns = tuple(values[13:]) + (None,) * (len(UNIT_COLUMNS) - len(values))
                units[key] = (key, study, strategy, evaluation, seed, result, config,
                              values[11], values[12], columns)
    if "settings" not in meta:
        raise ConfigError("results", str(path.parent), "a results store whose settings can be "
                          "read (they are damaged: move results.sqlite away to start afresh)")
    tmp = path.with_name(path.name + ".repair.tmp")
    for leftover in (tmp, Path(f"{tmp}-wal"), Path(f"{tmp}-shm")):
        leftover.unlink(missing_ok=True)
    store = ResultsStore(tmp)
    with store.transaction():
        for key, value in meta.items():
            store.db.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)",
                             (key, json.dumps(value, sort_keys=True)))
        for key, study, strategy, evaluation, seed, result, config, version, finished, \
                columns in units.values():
            fit = result.get("fit") or {}
            store.db.execute(
                "INSERT OR REPLACE " + _INSERT,
                (key, study, strategy, evaluation, seed, fit.get("t_f"), fit.get("lambda"),
                 fit.get("k"), fit.get("fraction_found"), json.dumps(result),
                 json.dumps(config, sort_keys=True), version, finished, *columns))
    store.db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    store.close()
    damaged = path.with_name(path.name + ".damaged")
    n = 1
    while damaged.exists():
        n += 1
        damaged = path.with_name(f"{path.name}.damaged-{n}")
    os.replace(path, damaged)
    for side in ("-wal", "-shm"):
        extra = Path(f"{path}{side}")
        if extra.exists():
            os.replace(extra, Path(f"{damaged}{side}"))
    for side in ("-wal", "-shm"):
        Path(f"{tmp}{side}").unlink(missing_ok=True)
    os.replace(tmp, path)
    return len(units), damaged


def settings_differ(old: dict, new: dict) -> list[str]:
    """What a folder's settings and this run's differ in, naming the world keys themselves
    (`trial_length_s (the folder's 60.0, this run's 120.0)`), not just "config"."""
    out = []
    for key in new:
        if key == "scale_numbers" or old.get(key) == new[key]:
            continue
        if key == "overrides" and old.get("config") != new.get("config"):
            continue  # the world keys below say it
        a, b = old.get(key), new[key]
        if key in ("config", "overrides") and isinstance(a, dict) and isinstance(b, dict):
            for sub in sorted(set(a) | set(b)):
                if a.get(sub) != b.get(sub):
                    out.append(f"{sub} (the folder's {a.get(sub)!r}, this run's {b.get(sub)!r})")
        else:
            out.append(f"{key} (the folder's {a!r}, this run's {b!r})")
    return out
