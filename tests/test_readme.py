"""The README's promises that can be checked without running them: CI runs its set-up
commands as written, and what it names (commands, scripts, pictures, flags) exists."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from vlascope_gym.cli import COMMANDS, build_parser

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _section(title: str) -> str:
    match = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## )", README, re.S | re.M)
    assert match, f"README has no '## {title}' section"
    return match.group(1)


def _bash_blocks(text: str) -> list[str]:
    return re.findall(r"```bash\n(.*?)```", text, re.S)


def test_the_setup_is_two_commands_that_ci_runs_verbatim():
    blocks = _bash_blocks(_section("Set-up"))
    commands = [line for block in blocks for line in block.splitlines() if line.strip()]
    assert len(commands) == 2, commands
    assert "vlascope demo" in commands[0] and "[test]" in commands[1]
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    for command in commands:
        assert command in ci, f"README set-up command not run by .ci/run: {command}"


def test_no_unfilled_markers():
    assert "@@" not in README


def _vlascope_invocations() -> list[list[str]]:
    calls = []
    for block in _bash_blocks(README):
        for line in block.replace("\\\n", " ").splitlines():
            for part in line.split("&&"):
                words = part.split("#")[0].split()
                if words[:1] == ["vlascope"]:
                    calls.append(words[1:])
    return calls


def test_every_vlascope_command_in_the_readme_parses():
    calls = _vlascope_invocations()
    assert {c[0] for c in calls} >= {"demo", "collect", "train", "evaluate"}
    parser = build_parser()
    for words in calls:
        assert words[0] in COMMANDS
        parser.parse_args(words)  # SystemExit (a failed test) on an unknown flag


@pytest.mark.parametrize(
    "path", sorted(set(re.findall(r"(?:examples|benchmarks|scripts)/[\w/]+\.(?:py|sh)", README)))
)
def test_named_scripts_exist(path):
    assert (ROOT / path).is_file(), path


@pytest.mark.parametrize("path", sorted(set(re.findall(r"\]\(([^)]+\.png)\)", README))))
def test_pictures_exist(path):
    assert (ROOT / path).is_file(), path


def test_bench_lists_and_checks_the_benchmarks(capsys):
    from vlascope_gym.cli import main

    assert main(["bench"]) == 0
    listed = capsys.readouterr().out
    assert "env_speed" in listed and "monitor_overhead" in listed
    assert main(["bench", "no_such_benchmark"]) == 2
    assert "expected one of" in capsys.readouterr().out
