"""The command line's two consoles: results on stdout, progress and messages on stderr."""

from __future__ import annotations

from rich.console import Console

# soft_wrap: a message is one line whatever the terminal width (or none, in a pipe),
# so long paths never split a line that scripts and tests grep for.
err = Console(stderr=True, soft_wrap=True)
out = Console(soft_wrap=True)
