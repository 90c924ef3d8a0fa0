"""Every command that writes, against a full disk (a small tmpfs, filled), a read-only folder (a
tmpfs mounted read-only), a file where a folder should be, and a special file (a FIFO): one line
naming the path, exit 2, no traceback, nothing left behind. Mounting needs root: the table is
skipped where mount is refused."""
import os
import subprocess

import pytest

from kilobot_sim.commands.main import main

WORLD = ["--world", "trial_length_s=10"]


@pytest.fixture(scope="module")
def places(tmp_path_factory):
    root = tmp_path_factory.mktemp("fs")
    full, ro = root / "full", root / "ro"
    full.mkdir()
    ro.mkdir()
    mounted = []
    try:
        for where, opts in ((full, "size=16k"), (ro, "size=16k,ro")):
            r = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(where)],
                               capture_output=True)
            if r.returncode != 0:
                pytest.skip("mount is not allowed here (needs root)")
            mounted.append(where)
        with open(full / "filler", "wb", buffering=0) as f:  # fill the disk to the last byte
            try:
                while True:
                    f.write(b"\0" * 512)
            except OSError:
                pass
        (root / "afile").write_text("a file\n")
        os.mkfifo(root / "fifo")
        # a store to export and merge from
        assert main(["study", "lmcrw-sweep", "--scale", "tiny", *WORLD, "--no-progress",
                     "--results", str(root / "store")]) == 0
        yield root
    finally:
        for where in mounted:
            subprocess.run(["umount", "-l", str(where)], check=False)


# (command with {P} for the path written, the kind of path: folder or file)
WRITERS = [
    ("evaluate --trials 2 --set trial_length_s=10 --no-progress --out {P}", "folder"),
    ("network --nodes 6 --network-seed 1 --out {P}", "file"),
    ("network --nodes 6 --network-seed 1 --fixed-states 2 --export-authors {P}", "file"),
    ("trajectories --trial 0 --set trial_length_s=10 --out {P}", "folder"),
    ("study lmcrw-sweep --scale tiny --world trial_length_s=10 --no-progress --results {P}",
     "folder"),
    ("study export --scale tiny --world trial_length_s=10 --results {store} --out {P}", "file"),
    ("study merge {store} --into {P}", "folder"),
    ("launch swarm --trials 1 --trial-length-s 10 --log {P}", "file"),
    ("launch evolve --nodes 6 --population 4 --generations 1 --checkpoint {P}", "file"),
]
CONDITIONS = ["full disk", "read-only", "a file in the path", "a special file"]


def _tree(root):
    return sorted((str(p.relative_to(root)), p.is_dir(), p.is_dir() or p.stat().st_size)
                  for p in root.rglob("*")
                  if not p.is_fifo() and p.parts[len(root.parts)] != "store")  # the source


@pytest.mark.parametrize("condition", CONDITIONS)
@pytest.mark.parametrize("command, kind", WRITERS, ids=[c.split(" --")[0] for c, _ in WRITERS])
def test_a_writing_command_on_a_bad_file_system_is_one_line_and_writes_nothing(
        places, capsys, command, kind, condition):
    target = {"full disk": places / "full" / "out",
              "read-only": places / "ro" / "out",
              "a file in the path": places / "afile" / "out",
              "a special file": places / "fifo"}[condition]
    if kind == "file" and condition != "a special file":
        target = target.with_suffix(".json")
    before = _tree(places)
    argv = command.format(P=target, store=places / "store").split()
    capsys.readouterr()
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert str(target) in lines[0] or str(target.parent) in lines[0], lines[0]
    assert _tree(places) == before  # nothing written, no .tmp left
