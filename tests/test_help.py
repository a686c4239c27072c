"""Every command's `--help`, pinned: the text a user reads is part of the command-line contract.

`tests/golden/help.txt` holds the help of every command and group at a fixed width of 120
columns. A refactor of the command line must leave it as it is; a change of an option or its
help is deliberate and rewrites the file: `python tests/test_help.py > tests/golden/help.txt`.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

GOLDEN = Path(__file__).parent / "golden" / "help.txt"
COMMANDS = [
    [],
    ["scenario"],
    ["scenario", "show"],
    ["scenario", "validate"],
    ["evaluate"],
    ["train"],
    ["sitl"],
    ["run"],
    ["replay"],
    ["experiment"],
    ["sweep"],
    ["recover"],
    ["bench"],
]


def help_text() -> str:
    env = {**os.environ, "COLUMNS": "120", "TERM": "dumb", "NO_COLOR": "1"}
    parts = []
    for words in COMMANDS:
        proc = subprocess.run(
            [sys.executable, "-m", "controller.cli", *words, "--help"],
            capture_output=True,
            text=True,
            env=env,
            cwd=Path(__file__).resolve().parent.parent,
            timeout=120,
        )
        parts.append(f"=== rescue-ctl {' '.join(words)} --help (exit {proc.returncode})\n{proc.stdout + proc.stderr}\n")
    return "".join(parts)


@pytest.mark.slow
def test_every_commands_help_is_the_stored_text():
    assert help_text() == GOLDEN.read_text()


if __name__ == "__main__":
    sys.stdout.write(help_text())
