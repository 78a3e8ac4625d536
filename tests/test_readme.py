"""Every code block of README.md works as written.

* Each ```python block runs on its own (a reader copies one block), in a fresh interpreter with a temporary
  working directory; it must exit 0.
* Each ```bash block (and each inline `make ...` / `auv-formation ...` span of the prose) is parsed, not
  executed: a ``make`` target must exist in the Makefile; an ``auv-formation`` command must name a
  subcommand whose parser accepts every flag and value on the line (the parser runs; the command's work
  does not); ``python script.py`` / ``python -m module`` must name an existing script or module.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
FENCE = re.compile(r"^```(\w*)[^\n]*\n(.*?)^```[ \t]*$", re.M | re.S)
INLINE = re.compile(r"(?<!`)`((?:make|auv-formation) [^`]+)`(?!`)")
NOT_CHECKED = {"cd", "git", "pip", "source", "export", "cp", "ls", "cat"}  # shell commands with no project flags
PYTHON = {"python", "python3"}


@dataclass(frozen=True)
class Block:
    lang: str
    code: str
    line: int  # 1-based line of the opening fence

    @property
    def label(self) -> str:
        first = next((x for x in self.code.splitlines() if x.strip()), "")
        return f"README.md:{self.line} {first.strip()[:50]}"


def readme_blocks(text: str) -> list[Block]:
    """The fenced code blocks of a Markdown text, with their language tag and line."""
    return [Block(m.group(1).lower(), m.group(2), text.count("\n", 0, m.start()) + 1) for m in FENCE.finditer(text)]


def shell_commands(block_code: str) -> list[list[str]]:
    """The commands of a shell block, one per line (comments dropped, ``\\`` continuations joined)."""
    joined = block_code.replace("\\\n", " ")
    commands = []
    for line in joined.splitlines():
        for part in re.split(r"&&|;", line):
            words = shlex.split(part, comments=True)
            if words:
                commands.append(words)
    return commands


def inline_commands(text: str) -> list[list[str]]:
    """The ``make ...`` / ``auv-formation ...`` commands quoted inline in the prose (outside fences)."""
    prose = FENCE.sub("", text)
    return [shlex.split(m.group(1)) for m in INLINE.finditer(prose)]


def make_targets(makefile: Path) -> set[str]:
    rule = re.compile(r"^([A-Za-z0-9_.-]+(?:[ \t]+[A-Za-z0-9_.-]+)*)[ \t]*:(?!=)", re.M)
    return {t for m in rule.finditer(makefile.read_text()) for t in m.group(1).split()}


class _Parsed(Exception):
    """Raised by the patched parser once a command's arguments have been parsed: stop before any work."""

    def __init__(self, prog: str, extras: list[str]) -> None:
        super().__init__(prog)
        self.prog, self.extras = prog, extras


def parse_only(argv: list[str]) -> _Parsed:
    """Run ``auv-formation argv`` up to (and including) its argument parsing, and no further."""
    from auv_formation_env import cli

    original = argparse.ArgumentParser.parse_known_args

    def stop_after_parsing(self, args=None, namespace=None):
        _, extras = original(self, args, namespace)
        raise _Parsed(self.prog, list(extras))

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(argparse.ArgumentParser, "parse_known_args", stop_after_parsing)
        try:
            code = cli.main(argv)
        except _Parsed as parsed:
            return parsed
    pytest.fail(f"'auv-formation {' '.join(argv)}' did not reach its argument parser (exit status {code})")


def check_command(words: list[str], capsys) -> None:
    """Assert that a README shell command exists as written (see the module docstring)."""
    capsys.readouterr()  # drop earlier output
    prog = Path(words[0]).name
    if prog == "make":
        missing = [t for t in words[1:] if not t.startswith("-") and "=" not in t
                   and t not in make_targets(ROOT / "Makefile")]
        assert not missing, f"make target(s) {missing} not in the Makefile"
    elif prog == "auv-formation":
        parsed = parse_only(words[1:])
        err = capsys.readouterr().err
        assert not parsed.extras, f"{parsed.prog}: unrecognised arguments {parsed.extras}"
        assert "error" not in err, err
    elif prog in PYTHON:
        if words[1:2] == ["-m"]:
            import importlib.util

            assert importlib.util.find_spec(words[2]) is not None, f"no module {words[2]!r}"
        else:
            assert (ROOT / words[1]).is_file(), f"no script {words[1]!r}"
    else:
        assert prog in NOT_CHECKED, f"README command {prog!r} is neither checked nor listed in NOT_CHECKED"


TEXT = README.read_text(encoding="utf-8")
BLOCKS = readme_blocks(TEXT)
PY_BLOCKS = [b for b in BLOCKS if b.lang in ("python", "py")]
SHELL = [(f"{b.label} | {' '.join(c)}", c) for b in BLOCKS if b.lang in ("bash", "sh", "shell", "console")
         for c in shell_commands(b.code)]
SHELL += [(f"README.md inline | {' '.join(c)}", c) for c in inline_commands(TEXT)]


def test_readme_has_code_blocks():
    assert PY_BLOCKS and SHELL



@pytest.mark.parametrize("block", PY_BLOCKS, ids=[b.label for b in PY_BLOCKS])
def test_python_block_runs(block, tmp_path):
    script = tmp_path / "block.py"
    script.write_text(block.code, encoding="utf-8")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
           "MPLBACKEND": "Agg", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, f"{block.label} failed:\n{proc.stderr[-3000:]}"


@pytest.mark.parametrize(("label", "words"), SHELL, ids=[s[0] for s in SHELL])
def test_shell_command_exists(label, words, capsys):
    check_command(words, capsys)


# ---------------------------------------------------------------------------------------------------
# the checker itself must catch what it is for


def test_checker_rejects_unknown_flag_target_and_subcommand(capsys):
    with pytest.raises(AssertionError, match="unrecognised"):
        check_command(["auv-formation", "train", "--algoo", "ppo"], capsys)
    with pytest.raises(AssertionError, match="not in the Makefile"):
        check_command(["make", "no-such-target"], capsys)
    with pytest.raises(pytest.fail.Exception, match="did not reach"):
        check_command(["auv-formation", "trian"], capsys)
    with pytest.raises(pytest.fail.Exception, match="did not reach"):  # a bad value fails in the parser
        check_command(["auv-formation", "demo", "--steps", "many"], capsys)
    with pytest.raises(AssertionError, match="no script"):
        check_command(["python", "scripts/no_such_script.py"], capsys)
    check_command(["auv-formation", "train", "--algo", "ppo", "--copies", "16"], capsys)
    check_command(["make", "test"], capsys)


def test_block_parsing():
    text = "a\n```python\nx = 1\n```\n\n```bash\nmake demo  # run it\nauv-formation train \\\n  --algo ppo\n```\n"
    blocks = readme_blocks(text)
    assert [(b.lang, b.line) for b in blocks] == [("python", 2), ("bash", 6)]
    assert shell_commands(blocks[1].code) == [["make", "demo"], ["auv-formation", "train", "--algo", "ppo"]]
    assert inline_commands("run `make test` or `auv-formation demo --steps 5`; `x`") == [
        ["make", "test"], ["auv-formation", "demo", "--steps", "5"]]


# ---------------------------------------------------------------------------------------------------
# the training example: its budget runs for minutes, so CI runs a smoke version of the same command


def training_example() -> list[str]:
    """The README's training example: the first ``auv-formation train`` command of the "RL agents" section."""
    section = TEXT[TEXT.index("## RL agents"):]
    for b in readme_blocks(section):
        for words in shell_commands(b.code) if b.lang in ("bash", "sh") else ():
            if words[:2] == ["auv-formation", "train"]:
                return words
    pytest.fail("the RL agents section has no `auv-formation train` example")


def _with(words: list[str], flag: str, value: str) -> list[str]:
    out = list(words)
    if flag in out:
        out[out.index(flag) + 1] = value
    else:
        out += [flag, value]
    return out


def test_training_example_runs_as_a_smoke_version(tmp_path):
    pytest.importorskip("stable_baselines3")
    from auv_formation_env.agents.train import main

    words = training_example()
    assert "--total-steps" in words, "the training example must state its budget"
    argv = words[2:]
    for flag, value in (("--total-steps", "4096"), ("--eval-freq", "4096"), ("--eval-episodes", "2"),
                        ("--out", str(tmp_path)), ("--run-name", "smoke")):
        argv = _with(argv, flag, value)
    assert main(argv + ["--progress-bar", "false"]) == 0
    summary = tmp_path / "smoke" / "summary.json"
    assert summary.is_file() and (tmp_path / "smoke" / "final.zip").is_file()


# ---------------------------------------------------------------------------------------------------
# what the README promises, beyond its code: its length, its links, its tables, its measured figures

LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")
MAX_LINES = 260  # "a user's page, at most about 250 lines" (issue 23); the rest lives in docs/


def test_readme_is_a_page_not_a_notebook():
    assert len(TEXT.splitlines()) <= MAX_LINES
    assert "PLACEHOLDER" not in TEXT, "a README placeholder was left unfilled"
    for section in ("## Install", "## Two commands", "## Quick start", "## Leaderboard", "## Extending it",
                    "## RL agents", "## RL libraries", "## Speed", "## Running on a cluster", "## Citation"):
        assert section in TEXT, section


@pytest.mark.parametrize("target", sorted(set(LINK.findall(TEXT))))
def test_readme_links_exist(target):
    if target.startswith(("http://", "https://")):
        return
    assert (ROOT / target).exists(), f"README links {target!r}, which does not exist"


def _table_after(heading: str) -> list[list[str]]:
    """The cells of the first Markdown table in the section that starts with ``heading``."""
    section = TEXT[TEXT.index(heading):]
    rows = []
    for line in section.splitlines():
        if line.startswith("|"):
            rows.append([c.strip() for c in line.strip("|").split("|")])
        elif rows:
            break
    return [r for r in rows[2:]]  # drop the header and the |---| line


def test_leaderboard_table_names_real_policies_and_scenarios():
    from auv_formation_env.leaderboard.registry import available_policies
    from auv_formation_env.leaderboard.scenarios import LEADERBOARD_SCENARIOS

    section = TEXT[TEXT.index("## Leaderboard"):]
    header = next(line for line in section.splitlines() if line.startswith("| # |"))
    assert [c.strip() for c in header.strip("|").split("|")][4:] == list(LEADERBOARD_SCENARIOS)
    names = {row[1].strip("`") for row in _table_after("## Leaderboard")}
    assert names == set(available_policies())


def test_shipped_agents_table_is_what_ships():
    pytest.importorskip("stable_baselines3")
    from auv_formation_env import agents

    assert {row[0].strip("`") for row in _table_after("Shipped agents")} == set(agents.available())


_SI = {"k": 1e3, "M": 1e6, "": 1.0}
_FIGURE = re.compile(r"(\d+(?:\.\d+)?)([kM]?)")


def _rounds_to(figure: str, numbers: list[float]) -> bool:
    """Some number of ``numbers`` shown as ``figure`` ("178k", "2.70M"), to the digits ``figure`` has."""
    value, unit = figure[:-1] if figure[-1] in "kM" else figure, figure[-1] if figure[-1] in "kM" else ""
    decimals = len(value.split(".")[1]) if "." in value else 0
    return any(round(x / _SI[unit], decimals) == float(value) for x in numbers)


def test_speed_table_figures_come_from_the_measurements():
    """Every throughput of the README's speed table is one of the runs recorded in docs/performance.md."""
    diary = (ROOT / "docs" / "performance.md").read_text(encoding="utf-8")
    numbers = [float(x.replace(",", "")) for x in re.findall(r"\d{1,3}(?:,\d{3})+", diary)]
    rows = _table_after("## Speed")
    assert len(rows) >= 4
    for row in rows:
        for cell in row[1:3]:
            for figure in re.findall(r"\d+(?:\.\d+)?[kM]", cell):
                assert _rounds_to(figure, numbers), f"speed figure {figure} ({row[0]}) is not in docs/performance.md"


def test_training_example_states_the_range_it_measured():
    """The README's stated outcome of the training example is the range docs/training.md measured."""
    section = TEXT[TEXT.index("## RL agents"):]
    claim = re.search(r"ended between (-?\d+) and (-?\d+)", section)
    assert claim, "the RL agents section must state the training example's measured range"
    diary = (ROOT / "docs" / "training.md").read_text(encoding="utf-8")
    finals = [float(x) for x in re.findall(r"^\| seed \d+ \|[^\n]*\| (-?\d+(?:\.\d+)?) \|", diary, re.M)]
    assert len(finals) >= 2, "docs/training.md must give the final return of at least two seeds"
    lo, hi = sorted(float(x) for x in claim.groups())
    assert round(min(finals)) == lo and round(max(finals)) == hi
