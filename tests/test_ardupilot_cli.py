"""`--autopilot ardupilot` refuses what ArduCopter SITL cannot fly, before anything starts: exit 2 and one line."""

from __future__ import annotations

import pytest
from ardupilot_build import SHARED

from controller.cli.app import main


def _refused(args: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as exit_:
        main(args)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert exit_.value.code == 2 and len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


AP = ["--autopilot", "ardupilot", "--scenario", "px4-tiny"]


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["sitl", "--ardupilot", "{nb}"], "--ardupilot applies to --autopilot ardupilot"),
        (["sitl", *AP], "--ardupilot DIR or $RESCUE_ARDUPILOT_DIR"),
        (["sitl", *AP, "--ardupilot", "{nb}"], "no ArduCopter SITL build there"),
        (["sitl", "--autopilot", "ardupilot", "--scenario", "tiny", "--ardupilot", "{sh}"], "WPNAV_SPEED"),
        (["sitl", *AP, "--speedup", "8", "--ardupilot", "{sh}"], "at most 5× with 2 instances"),
        (["sitl", *AP, "--base-port", "15000", "--ardupilot", "{sh}"], "the instances' own ports"),
        (["sitl", *AP, "--signing-key", "k", "--ardupilot", "{sh}"], "unsigned"),
        (["run", "--sitl", *AP, "--policy", "greedy", "--ardupilot", "{nb}"], "no ArduCopter SITL build there"),
        (
            [
                "run",
                "--sitl",
                "--autopilot",
                "ardupilot",
                "--scenario",
                "tiny",
                "--policy",
                "greedy",
                "--ardupilot",
                "{sh}",
            ],
            "use --scenario px4-tiny",
        ),
    ],
)
def test_bad_ardupilot_options_are_one_line_and_exit_2(args, fragment, tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("RESCUE_ARDUPILOT_DIR", raising=False)
    if any("{sh}" in a for a in args) and not (SHARED / "bin" / "arducopter").is_file():
        pytest.skip(f"no ArduCopter SITL build at {SHARED}")
    line = _refused([a.format(nb=tmp_path / "not-ardupilot", sh=SHARED) for a in args], capsys)
    assert fragment in line, line
