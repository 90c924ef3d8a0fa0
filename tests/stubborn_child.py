"""A child for the launcher's process tests: `python -m tests.stubborn_child [ignore]` says
"ready" and sleeps until killed; with `ignore` it ignores SIGTERM, SIGINT and SIGHUP."""
import signal
import sys
import time

if "ignore" in sys.argv[1:]:
    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
print("ready", flush=True)
while True:
    time.sleep(1)
