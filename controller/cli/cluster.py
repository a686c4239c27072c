"""`--ray [ADDRESS]` of `rescue-ctl experiment` and `rescue-ctl sweep`: an option whose value may be left out,
the address itself is checked by `controller.experiments.distributed.check_address`."""

from __future__ import annotations

import typer.core

from controller.experiments.distributed import is_address


class RayOptionCommand(typer.core.TyperCommand):
    """A command whose `--ray` takes an optional address: a bare `--ray` means `local`.

    Click options take a value or none, not either; a bare `--ray` (last, or followed by
    something that is no address) gets `local` inserted before parsing.
    """

    def parse_args(self, ctx, args: list[str]) -> list[str]:
        args = list(args)
        for i, token in enumerate(args):
            if token == "--":
                break
            if token == "--ray" and (i + 1 == len(args) or not is_address(args[i + 1])):
                args.insert(i + 1, "local")
                break
        return super().parse_args(ctx, args)
