"""Process hygiene for node processes, apart from the ROS contract (msg_tools keeps names, QoS,
payloads and conversions): the DDS environment a run's processes start with, and the Fast DDS
shared-memory segments a killed participant leaves behind. Imports no ROS, so the launcher and the
tests can use it before rclpy is loaded."""
from __future__ import annotations

import os


def dds_environment(env: dict, domain: int | None = None) -> dict:
    """Environment for node processes: discovery kept on this host and a domain of the run's
    own, each unless the user already set it."""
    env = dict(env)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if domain is not None:
        env.setdefault("ROS_DOMAIN_ID", str(domain))
    return env


SHM_DIR = "/dev/shm"


def fastdds_shm_files() -> set[str]:
    """Fast DDS shared-memory segments and their locks (localhost discovery uses them)."""
    try:
        return {f for f in os.listdir(SHM_DIR) if f.startswith(("fastrtps_", "sem.fastrtps_"))}
    except OSError:
        return set()


def _mapped_shm_files() -> set[str]:
    used = set()
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/maps") as fh:
                for line in fh:
                    if SHM_DIR in line:
                        used.add(line.rsplit("/", 1)[-1].strip())
        except OSError:
            continue
    return used


def clean_fastdds_shm(before: set[str]) -> list[str]:
    """Remove the Fast DDS segments that appeared since `before` and no live process maps
    (what a killed participant leaves behind); return their names."""
    used = _mapped_shm_files()
    removed = []
    for name in sorted(fastdds_shm_files() - before):
        base = name[4:] if name.startswith("sem.") else name
        base = base[:-len("_mutex")] if base.endswith("_mutex") else base
        if name in used or base in used or base.removesuffix("_el") in used:
            continue
        try:
            os.unlink(os.path.join(SHM_DIR, name))
            removed.append(name)
        except OSError:
            pass
    return removed
