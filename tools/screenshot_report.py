"""Screenshot a study report's HTML with headless Chromium, to look at it as a reader would.

Usage: python tools/screenshot_report.py RESULTS_DIR/report/report.html OUT.png [WIDTH HEIGHT]
Needs a Chromium on PATH (chromium, chromium-headless-shell, google-chrome); it is not a
dependency of the project.
"""
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

BROWSERS = ("chromium", "chromium-headless-shell", "chromium-browser", "google-chrome")


def main(argv) -> int:
    if len(argv) not in (2, 4):
        print(__doc__.strip().splitlines()[2], file=sys.stderr)
        return 2
    page, out = Path(argv[0]).resolve(), Path(argv[1]).resolve()
    width, height = (int(argv[2]), int(argv[3])) if len(argv) == 4 else (1280, 1400)
    browser = next((b for b in map(shutil.which, BROWSERS) if b), None)
    if browser is None:
        print("screenshot_report: no Chromium on PATH (" + ", ".join(BROWSERS) + ")",
              file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as profile:
        done = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu",
                               f"--user-data-dir={profile}", "--hide-scrollbars",
                               f"--window-size={width},{height}", f"--screenshot={out}",
                               page.as_uri()], capture_output=True, text=True, timeout=120)
    if done.returncode != 0 or not out.is_file():
        print(f"screenshot_report: {browser} failed: {done.stderr.strip()[-300:]}",
              file=sys.stderr)
        return 1
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
