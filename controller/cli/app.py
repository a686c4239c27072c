"""The `rescue-ctl` application: its commands in the order `--help` lists them, and the entry point.

Exit codes: 0 success; 2 bad input, with one line naming the problem; 1 a
runtime failure. Progress goes to stderr so that `--json` output stays clean.
"""

from __future__ import annotations

import sys

import typer

from controller.experiments.distributed import ClusterProblem, SweepFailed
from controller.policy.names import PolicyNameError
from policies.checkpoint import CheckpointError
from sitl.model.scenario import ScenarioError

from . import signals
from .bench import bench
from .checks import UsageProblem
from .cluster import RayOptionCommand
from .evaluate import evaluate
from .experiment import experiment
from .recover import recover_command
from .replay import replay
from .run import run
from .scenario import scenario_app
from .sitl import sitl_command
from .sweep import sweep as sweep_command
from .train import train

app = typer.Typer(
    name="rescue-ctl",
    help="Learned UAV rescue mission control (HG-MADDPG): slot model, baselines, SITL.",
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
app.add_typer(scenario_app, name="scenario")
app.command("sweep", cls=RayOptionCommand)(sweep_command)
app.command("recover")(recover_command)
app.command()(evaluate)
app.command()(train)
app.command("sitl")(sitl_command)
app.command()(run)
app.command()(replay)
app.command(cls=RayOptionCommand)(experiment)
app.command()(bench)


def _fail(message: str) -> None:
    """One line on stderr, exit code 2 (bad input)."""
    print("rescue-ctl: " + " ".join(message.split()), file=sys.stderr)
    sys.exit(2)


def main(argv: list[str] | None = None) -> None:
    previous = signals.install()
    try:
        _main(argv)
    finally:
        signals.restore(previous)


def _main(argv: list[str] | None) -> None:
    command = typer.main.get_command(app)
    try:
        code = command.main(args=argv, prog_name="rescue-ctl", standalone_mode=False)
    except (ScenarioError, UsageProblem, CheckpointError, PolicyNameError, ClusterProblem) as exc:
        _fail(str(exc))
    except SweepFailed:  # logged where it was raised; the finished runs are kept
        sys.exit(1)
    except typer.Abort:
        print("rescue-ctl: interrupted" + (f" by {signals.name()}" if signals.received else ""), file=sys.stderr)
        sys.exit(signals.exit_code())
    except typer.TyperException as exc:  # usage errors from the parser
        if type(exc).__name__ == "NoArgsIsHelpError":  # help was shown: not an error
            sys.exit(0)
        message = exc.format_message() if hasattr(exc, "format_message") else str(exc)
        _fail(f"{message} (see rescue-ctl --help)")
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
