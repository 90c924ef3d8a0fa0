"""Process hygiene for node processes, apart from the ROS contract (msg_tools keeps names, QoS,
payloads and conversions): the DDS environment a run's processes start with, the Fast DDS
profiles every node of this package starts with, and the Fast DDS shared-memory segments a killed
participant leaves behind. Imports no ROS, so the launcher and the tests can use it before rclpy
is loaded."""
from __future__ import annotations

import os
from pathlib import Path

#: Fast DDS's environment variable for an XML profiles file (Fast DDS 2.x, as Jazzy ships it)
PROFILES_VARIABLE = "FASTRTPS_DEFAULT_PROFILES_FILE"
#: the profiles file: a service waits up to 5 s (not Fast DDS's 100 ms) for a new client's
#: response reader before it answers (the file says why)
PROFILES_FILE = Path(__file__).with_name("fastdds_profiles.xml")
#: the profiles file Fast DDS also loads from the working folder (unless SKIP_DEFAULT_XML_FILE=1)
USER_DEFAULT_FILE = "DEFAULT_FASTRTPS_PROFILES.xml"


def fastdds_profiles(env, cwd: str = ".") -> None:
    """Point Fast DDS at this package's profiles file in `env` (a dict, or os.environ before
    rclpy.init) unless the user has profiles of their own: a file named in the variable (or in
    Fast DDS 3's spelling), or the DEFAULT_FASTRTPS_PROFILES.xml in the working folder `cwd`
    that Fast DDS would load after ours (its profile of the same name would then be refused)."""
    own_default = env.get("SKIP_DEFAULT_XML_FILE") != "1" \
        and os.path.isfile(os.path.join(cwd, USER_DEFAULT_FILE))
    if PROFILES_FILE.is_file() and not own_default and not env.get(PROFILES_VARIABLE) \
            and not env.get("FASTDDS_DEFAULT_PROFILES_FILE"):
        env[PROFILES_VARIABLE] = str(PROFILES_FILE)


def dds_environment(env: dict, domain: int | None = None) -> dict:
    """Environment for node processes: discovery kept on this host, a domain of the run's own
    and this package's Fast DDS profiles, each unless the user already set it."""
    env = dict(env)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if domain is not None:
        env.setdefault("ROS_DOMAIN_ID", str(domain))
    fastdds_profiles(env)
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
