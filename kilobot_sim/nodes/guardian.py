"""The launcher's guardian: it ends the launcher's children when the launcher dies without
stopping them (SIGKILL, a crash), stopped (SIGSTOP, Ctrl-Z) children included, which the
kernel's PR_SET_PDEATHSIG alone cannot end: a stopped process keeps a SIGTERM pending.

launcher.ProcessGroup runs this file by itself (`python guardian.py GRACE_S`, without the
package's imports, in a session of its own) and writes to its stdin one line per child: `+PID`
when it starts one (the child leads a process group of its own), `-PID` once it has reaped it.
At the end of its input, when the launcher has ended by any means, each group still listed gets
SIGCONT (a stopped child then acts on the SIGTERM its parent's death sent it), SIGTERM after
TERM_AFTER_S, and SIGKILL after GRACE_S.
"""
import os
import signal
import sys
import time

TERM_AFTER_S = 1.0


def read_groups(lines) -> list[int]:
    """The process groups still listed after `+PID` and `-PID` lines (others are passed over)."""
    groups: dict[int, None] = {}
    for line in lines:
        line = line.strip()
        if line[:1] in ("+", "-") and line[1:].isdigit():
            if line[0] == "+":
                groups[int(line[1:])] = None
            else:
                groups.pop(int(line[1:]), None)
    return list(groups)


def alive(pgid: int) -> bool:
    """Whether the group's leader still runs (a zombie waiting for its new parent does not)."""
    try:
        with open(f"/proc/{pgid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False
    except OSError:  # no /proc: ask the kernel
        try:
            os.killpg(pgid, 0)
            return True
        except OSError:
            return False


def signal_groups(groups, sig) -> None:
    for pgid in groups:
        try:
            os.killpg(pgid, sig)
        except OSError:
            pass  # gone already


def end_groups(groups, grace_s: float) -> None:
    signal_groups(groups, signal.SIGCONT)
    start = time.monotonic()
    termed = False
    while True:
        groups = [g for g in groups if alive(g)]
        if not groups:
            return
        waited = time.monotonic() - start
        if waited >= grace_s:
            signal_groups(groups, signal.SIGKILL)
            return
        if not termed and waited >= TERM_AFTER_S:
            signal_groups(groups, signal.SIGTERM)
            signal_groups(groups, signal.SIGCONT)
            termed = True
        time.sleep(0.05)  # the children's own exit


def main() -> int:
    # a Ctrl-C or a closed terminal must not end the guardian before the children
    for sig in (signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    grace_s = float(sys.argv[1]) if len(sys.argv) > 1 else 4.0
    end_groups(read_groups(sys.stdin), grace_s)
    return 0


if __name__ == "__main__":
    sys.exit(main())
