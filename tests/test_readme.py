"""The README a newcomer reads: short, true to CI, its links alive, its example runnable, every
command in its table."""
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()


def test_the_readme_fits_on_three_screens():
    assert len(README.splitlines()) <= 160


def test_ci_runs_the_readmes_own_set_up_and_test_commands():
    ci = [ln.strip() for ln in (ROOT / ".ci" / "run").read_text().splitlines()
          if ln.strip() and not ln.lstrip().startswith(("#", "set ", "cd ", "export "))]
    block = README.split("```bash", 1)[1].split("```", 1)[0]
    commands = [ln.strip() for ln in block.splitlines() if ln.strip() and not ln.startswith("#")]
    setup, main_job, tests = commands
    assert ci[0] == setup and ci[1] == tests
    assert main_job.startswith(".venv/bin/kilobot-swarm study headline")
    # the typed interfaces are built into the venv before the package that imports them
    steps = setup.split(" && ")
    assert steps.index("bash tools/build_interfaces.sh .venv") < steps.index(
        ".venv/bin/pip install -q --no-deps -e .")


def test_every_relative_link_in_the_readme_and_docs_exists():
    pages = [ROOT / "README.md", ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").rglob("*.md"))]
    for page in pages:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text()):
            if "://" in target or target.startswith("data:"):
                continue
            assert (page.parent / target).exists(), f"{page.relative_to(ROOT)}: {target}"


def test_every_command_and_study_is_in_the_readmes_table():
    import argparse

    from kilobot_sim.commands.main import build_parser
    from kilobot_sim.commands.study import CHOICES

    table = README.split("## Commands", 1)[1].split("\n## ", 1)[0]
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    for command in sub.choices:
        assert f"`kilobot-swarm {command}" in table, command
    for study in CHOICES:
        assert re.search(rf"`{re.escape(study)}`|study {re.escape(study)}`", table), study


def test_the_python_example_evaluates_a_strategy_and_prints_its_t_f(capsys):
    code = README.split("```python", 1)[1].split("```", 1)[0]
    assert len(code.strip().splitlines()) == 5
    assert "trials=20" in code
    exec(compile(code.replace("trials=20", "trials=2"), "README.md", "exec"), {})
    assert re.fullmatch(r"t_f = ([0-9]+|inf|nan) s, [0-9]+% found\n", capsys.readouterr().out)
