"""Run folders: a manifest of what the run is, finished chunks of trials, then the results.

A run folder holds `manifest.json` (the full config, controller, seed and code version),
`chunks/` with each finished chunk of trials (written atomically), and at the end
`records.csv`, `results.json` and `config.yaml`. Re-running the same command resumes from the
finished chunks; a folder that holds a different run is refused.
"""
from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import yaml

from kilobot_sim.config import ConfigError

CHUNK_TRIALS = 25


def code_version() -> str:
    try:
        from importlib.metadata import version

        v = version("kilobot_swarm")
    except Exception:
        v = "unknown"
    try:
        here = Path(__file__).resolve().parent
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here,
                                capture_output=True, text=True, timeout=5).stdout.strip()
        if commit:
            v += f"+{commit}"
    except (OSError, subprocess.SubprocessError):
        pass
    return v


def named(exc: OSError, path) -> OSError:
    """The error with the path it happened on (a failed write of a full disk names none)."""
    if exc.filename is None:
        return OSError(exc.errno, exc.strerror or str(exc), str(path))
    return exc


@contextlib.contextmanager
def removed_if_failed(path: Path, errors: tuple = (OSError,)):
    """A folder a command makes: if the command fails with one of `errors` (a full disk), the
    folders it made for it go again with what they hold, so a failed command leaves nothing
    behind. A folder that existed before is left as it is; so is everything on Ctrl-C (an
    interrupted run resumes from what it kept)."""
    path = Path(path)
    if path.exists():
        yield
        return
    top = path
    while not top.parent.exists() and top.parent != top.parent.parent:
        top = top.parent
    try:
        yield
    except errors:
        shutil.rmtree(top, ignore_errors=True)
        raise


def _atomic_write(path: Path, mode: str, write) -> None:
    """write(file) into a temporary file beside path, then move it over path: a reader sees the
    old file or the whole new one. A failure leaves no .tmp; an OSError names the path."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        raise named(exc, path) from None
    try:
        with os.fdopen(fd, mode) as fh:
            write(fh)
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise named(exc, path) from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    _atomic_write(path, "w", lambda fh: fh.write(text))


def atomic_save_npz(path: Path, **arrays) -> None:
    _atomic_write(path, "wb", lambda fh: np.savez(fh, **arrays))


def check_creatable(key: str, path: Path, folder: bool = True) -> None:
    """Refuse (ConfigError) a path that cannot be made: its nearest existing ancestor must be a
    writable folder, and an existing path must be a folder (or, for a file, not a folder).
    Touches nothing."""
    path = Path(path)
    if path.exists():
        if folder and not path.is_dir():
            raise ConfigError(key, str(path), "a folder path (this is a file)")
        if not folder and path.is_dir():
            raise ConfigError(key, str(path), "a file path, not a folder")
        if not folder and not path.is_file():
            raise ConfigError(key, str(path), "a regular file path (this is a special file)")
        if not os.access(path if folder else path.parent, os.W_OK):
            raise ConfigError(key, str(path), "a path this user may write")
        return
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(key, str(path), f"a path that can be created ({parent} is not a "
                          "writable folder)")


def check_room(key: str, path: Path) -> None:
    """Refuse (ConfigError) a path on a disk that cannot take a byte more: a probe file written,
    synced and removed in its nearest existing folder. For what nodes will write, checked
    before any node starts."""
    parent = Path(path).parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    try:
        fd, probe = tempfile.mkstemp(dir=parent, prefix=".kilobot-probe-")
    except OSError as exc:
        raise ConfigError(key, str(path), f"a path with room to write ({exc.strerror})") from None
    try:
        os.write(fd, b"\0")
        os.fsync(fd)
    except OSError as exc:
        raise ConfigError(key, str(path), f"a path with room to write ({exc.strerror})") from None
    finally:
        os.close(fd)
        os.unlink(probe)


def run_key(manifest: dict) -> str:
    """Hash of what determines a run's records (not the code version, not the thread count)."""
    keyed = {k: manifest[k] for k in ("config", "controller", "seed", "evaluation", "trials",
                                      "chunk_trials")}
    return hashlib.sha256(json.dumps(keyed, sort_keys=True).encode()).hexdigest()[:16]


class RunFolder:
    def __init__(self, path: Path, manifest: dict):
        self.path = Path(path)
        self.manifest = dict(manifest, key=run_key(manifest))

    def check(self) -> None:
        """Refuse a folder that holds something else, or that cannot be made; touches nothing."""
        if self.path.exists() and not self.path.is_dir():
            raise ConfigError("out", str(self.path), "a directory path")
        check_creatable("out", self.path)
        existing = self.path / "manifest.json"
        if existing.is_file():
            try:
                old = json.loads(existing.read_text())
            except json.JSONDecodeError:
                raise ConfigError("out", str(self.path), "a run folder with a readable manifest.json") from None
            if old.get("key") != self.manifest["key"]:
                differing = [k for k in ("config", "controller", "seed", "evaluation", "trials")
                             if old.get(k) != self.manifest.get(k)]
                raise ConfigError("out", str(self.path),
                                  "a new folder or one holding this same run (it holds a run that "
                                  f"differs in {', '.join(differing) or 'its settings'})")
        elif self.path.is_dir() and any(self.path.iterdir()):
            raise ConfigError("out", str(self.path), "a new or empty folder, or a previous run's folder")

    def start(self) -> None:
        self.check()
        if not (self.path / "manifest.json").is_file():
            atomic_write_text(self.path / "manifest.json", json.dumps(self.manifest, indent=1) + "\n")

    def chunk_path(self, start: int) -> Path:
        return self.path / "chunks" / f"trials_{start:07d}.npz"

    CHUNK_FIELDS = ("trials", "first_passage_steps", "final_poses", "targets", "run_key")

    def load_chunk(self, start: int, trials=None, robots: int | None = None):
        """A finished chunk's arrays, or None if it is missing or damaged (then it is run
        again). A chunk of another run (another run key) is refused: ConfigError."""
        p = self.chunk_path(start)
        if not p.is_file():
            return None
        try:
            with np.load(p, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except Exception:  # noqa: BLE001 - zero bytes, truncated zip, bad header: run it again
            return None
        if set(data) != set(self.CHUNK_FIELDS):
            return None
        if str(data["run_key"]) != self.manifest["key"]:
            raise ConfigError("out", str(p), "chunks of this run only (this chunk belongs to run "
                              f"{str(data['run_key'])[:16]!r}, the folder to "
                              f"{self.manifest['key']!r}); remove it or use a new folder")
        n = data["trials"].shape[0] if data["trials"].ndim == 1 else -1
        ok = (n > 0 and (trials is None or np.array_equal(data["trials"], trials))
              and data["first_passage_steps"].shape[0] == n and data["final_poses"].shape[0] == n
              and data["targets"].shape == (n, 2)
              and (robots is None or data["first_passage_steps"].shape == (n, robots)))
        if not ok:
            return None
        del data["run_key"]
        return data

    def save_chunk(self, start: int, records) -> None:
        atomic_save_npz(self.chunk_path(start), trials=records.trials,
                        first_passage_steps=records.first_passage_steps,
                        final_poses=records.final_poses, targets=records.targets,
                        run_key=np.array(self.manifest["key"]))

    def write_results(self, records, results: dict, config_yaml: str, paper_unit: bool) -> None:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        header = ["trial", "robot", "found", "first_passage_s"]
        if paper_unit:
            header.append("first_passage_paper_s")
        w.writerow(header)
        t_s = records.first_passage_s()
        t_p = records.first_passage_kilo_ticks() / 32.0
        for b, trial in enumerate(records.trials):
            for r in range(records.found.shape[1]):
                row = [int(trial), r, int(records.found[b, r]), f"{t_s[b, r]:.6g}"]
                if paper_unit:
                    row.append(f"{t_p[b, r]:.6g}")
                w.writerow(row)
        atomic_write_text(self.path / "records.csv", buf.getvalue())
        atomic_write_text(self.path / "config.yaml", config_yaml)
        atomic_write_text(self.path / "results.json", json.dumps(results, indent=1) + "\n")


def config_yaml(cfg_dict: dict) -> str:
    return yaml.safe_dump(cfg_dict, sort_keys=False)
