"""The README's commands are the ones that run: CI's entry point is the README's test command."""
from __future__ import annotations

import re

from tests.helpers import ROOT


def readme_commands() -> list[str]:
    block = re.search(r"```\n(.*?)```", (ROOT / "README.md").read_text(), re.S)
    assert block, "README.md has no command block"
    return [line for line in block.group(1).splitlines() if line.strip()]


def test_ci_runs_the_readme_test_command_word_for_word() -> None:
    ci = [line for line in (ROOT / ".ci/run").read_text().splitlines()
          if line.strip() and not line.startswith(("#", "set ", "cd "))]
    assert ci == [readme_commands()[1]]


def test_the_setup_script_is_there_and_runnable() -> None:
    script = ROOT / readme_commands()[1].split()[0]
    assert script.is_file() and script.stat().st_mode & 0o111
