"""Every bad input the command line meets: exit 2, one line naming the problem, no traceback,
nothing started, nothing existing overwritten (DESIGN.md: command-line contract).

Most cases run `controller.cli.app.main` in this process (the same entry point as the installed
command, without paying the torch import per case); the ones whose point is the process itself
(the SITL and `run --sitl` must refuse before anything starts) are real subprocesses.
"""

from __future__ import annotations

import asyncio
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from controller.cli.app import main
from mavlink_bridge.recorder import Recorder
from policies import checkpoint

# -- fixtures: files of the right kind with the wrong content ---------------------------------


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    from controller.decision.env import RescueEnv
    from controller.learning.train import _meta
    from sitl.model.scenario import load

    d = tmp_path_factory.mktemp("bad-input")
    scn = load("tiny")
    meta = _meta("maddpg", scn, 0, 0, RescueEnv(scn, 1, 0), {})  # a real checkpoint's metadata
    checkpoint.save(d / "empty-state.pt", meta, {})
    (d / "resume-empty").mkdir()
    checkpoint.save(d / "resume-empty" / "checkpoint.pt", meta, {})
    trained = d / "trained"
    trained.mkdir()
    for name in ("checkpoint.pt", "policy.pt", "scalars.csv"):
        (trained / name).write_bytes(b"precious " + name.encode())
    figs = d / "figs"
    figs.mkdir()
    (figs / "fig10.png").write_bytes(b"precious figure")
    (figs / "sweep.csv").write_text("precious sweep")
    (d / "stats.json").write_text('{"precious": 1}')
    with Recorder(d / "rec.mcap") as rec:
        for _ in range(200):
            rec.raw("uav0", "rx", os.urandom(60))
    data = (d / "rec.mcap").read_bytes()
    (d / "cut.mcap").write_bytes(data[: len(data) // 2])
    return {
        "dir": d,
        "empty": d / "empty-state.pt",
        "resume_empty": d / "resume-empty",
        "trained": trained,
        "figs": figs,
        "stats": d / "stats.json",
        "rec": d / "rec.mcap",
        "cut": d / "cut.mcap",
    }


def _in_process(args: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as exit_:
        main(args)
    err = capsys.readouterr().err
    assert exit_.value.code == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def _subprocess(args: list[str]) -> str:
    proc = subprocess.run([sys.executable, "-m", "controller.cli", *args], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    return lines[0]


def _fill(args: list[str], files: dict[str, Path]) -> list[str]:
    return [a.format(**files) for a in args]


# The table the cases are checked against: (command line, fragment of the one line).
# {name} is a path from the `files` fixture.
IN_PROCESS = [
    (["evaluate", "--seed", "-1", "--scenario", "tiny"], "'--seed'"),
    (["train", "--seed", "-1", "--scenario", "tiny", "--out", "{dir}/t-seed"], "'--seed'"),
    (["evaluate", "--policy", "{empty}", "--scenario", "tiny"], "holds no learner state"),
    (
        [
            "train",
            "--algo",
            "maddpg",
            "--resume",
            "--out",
            "{resume_empty}",
            "--scenario",
            "tiny",
            "--episodes",
            "1",
            "--worlds",
            "1",
        ],
        "holds no learner state",
    ),
    (["train", "--out", "/proc/nope", "--scenario", "tiny"], "--out = /proc/nope: cannot be created"),
    (["experiment", "fig10", "--out", "/proc/nope"], "--out = /proc/nope: cannot be created"),
    (["experiment", "fig10", "--seeds", "-1"], "--seeds = -1: must be ≥ 0 (0: 3 seeds, or 2 with --quick)"),
    (["replay", "{figs}"], "a folder, not a recording"),
    (["recover", "{figs}"], "a folder, not a recording"),
    (["train", "--set", "batch=-1", "--scenario", "tiny", "--out", "{dir}/t-batch"], "batch = -1: must be ≥ 1"),
    (["train", "--set", "gamma=nan", "--scenario", "tiny", "--out", "{dir}/t-gamma"], "gamma = nan: must be a finite"),
    (
        ["train", "--algo", "mappo", "--set", "clip=-0.2", "--scenario", "tiny", "--out", "{dir}/t-clip"],
        "clip = -0.2: must be > 0",
    ),
    (["train", "--lr", "nan", "--scenario", "tiny", "--out", "{dir}/t-lr"], "'--lr': nan: must be a finite number"),
    (["train", "--bc-weight", "nan", "--scenario", "tiny", "--out", "{dir}/t-bc"], "'--bc-weight': nan"),
    (
        ["train", "--demos", "greedy", "--demo-weight", "inf", "--scenario", "tiny", "--out", "{dir}/t-dw"],
        "'--demo-weight': inf",
    ),
    (
        ["train", "--out", "{trained}", "--scenario", "tiny"],
        "already holds checkpoint.pt, policy.pt, scalars.csv; add --resume",
    ),
    (["experiment", "fig10", "--out", "{figs}"], "already holds fig10.png; add --overwrite"),
    (["sweep", "--out", "{figs}"], "already holds sweep.csv; add --overwrite"),
    (["sweep", "--out", "/proc/nope/s"], "--out = /proc/nope/s: cannot be created"),
    (["replay", "{rec}", "--to", "999.1.1.1:14550"], "host '999.1.1.1' is not an IPv4 address"),
    (["replay", "{cut}", "--to", "127.0.0.1:9"], "cut short (no footer) (summarised and sent"),
    (
        ["run", "--connect", "udpin://10.9.9.9:14540", "--scenario", "tiny", "--policy", "greedy"],
        "'10.9.9.9' is not an IPv4 address of this machine",
    ),
    (
        ["run", "--connect", "udpin://127.0.0.1:70000", "--scenario", "tiny", "--policy", "greedy"],
        "expected udpin://HOST:PORT",
    ),
    (["sitl", "--api-host", "999.1.1.1", "--scenario", "tiny"], "host '999.1.1.1' is not an IPv4 address"),
    (["run", "--sitl", "--policy", "{empty}", "--scenario", "tiny"], "holds no learner state"),
    (["run", "--sitl", "--live", "--live-port", "70000", "--scenario", "tiny", "--policy", "greedy"], "'--live-port'"),
    (["run", "--sitl", "--live", "--live-port", "-1", "--scenario", "tiny", "--policy", "greedy"], "'--live-port'"),
    (
        ["run", "--sitl", "--record", "/proc/nope/x.mcap", "--scenario", "tiny", "--policy", "greedy"],
        "--record = /proc/nope/x.mcap: its folder /proc/nope does not exist",
    ),
    (["run", "--sitl", "--gcs", "999.1.1.1:14550", "--scenario", "tiny", "--policy", "greedy"], "host '999.1.1.1'"),
]


@pytest.mark.parametrize("args, fragment", IN_PROCESS, ids=[" ".join(a[:4]) for a, _ in IN_PROCESS])
def test_bad_command_lines_are_exit_2_with_one_line(args, fragment, files, capsys):
    line = _in_process(_fill(args, files), capsys)
    assert fragment in line, line
    assert "np.int64" not in line and "MissionItem" not in line


# The SITL and `run --sitl` are processes that serve or start children: refusing means exiting
# with 2 at once, before a socket is bound or a child started.
SUBPROCESS = [
    (["sitl", "--seed", "-1"], "'--seed'"),
    (["sitl", "--speedup", "inf"], "'--speedup': inf: must be a finite number > 0"),
    (["sitl", "--physics-hz", "nan"], "--physics-hz = nan"),
    (["sitl", "--stats", "/proc/nope/s.json"], "--stats = /proc/nope/s.json: its folder /proc/nope does not exist"),
    (["sitl", "--stats", "{stats}"], "already exists"),
    (["sitl", "--bind", "192.0.2.1"], "--bind = '192.0.2.1': not an IPv4 address of this machine"),
    (["sitl", "--bind", "nonsense"], "--bind = 'nonsense'"),
    (["run", "--sitl", "--seed", "-1", "--scenario", "tiny", "--policy", "greedy"], "'--seed'"),
    (["run", "--sitl", "--speedup", "inf", "--scenario", "tiny", "--policy", "greedy"], "'--speedup': inf"),
]


@pytest.mark.slow
@pytest.mark.parametrize("args, fragment", SUBPROCESS, ids=[" ".join(a[:3]) for a, _ in SUBPROCESS])
def test_processes_refuse_before_starting(args, fragment, files):
    line = _subprocess(_fill(args, files))
    assert fragment in line, line


def test_nothing_existing_is_overwritten(files, capsys):
    """The refused cases above leave the files they would have replaced as they were."""
    for args in (
        ["train", "--out", str(files["trained"]), "--scenario", "tiny"],
        ["experiment", "fig10", "--out", str(files["figs"])],
        ["sweep", "--out", str(files["figs"])],
    ):
        _in_process(args, capsys)
    for name in ("checkpoint.pt", "policy.pt", "scalars.csv"):
        assert (files["trained"] / name).read_bytes() == b"precious " + name.encode()
    assert (files["figs"] / "fig10.png").read_bytes() == b"precious figure"
    assert (files["figs"] / "sweep.csv").read_text() == "precious sweep"
    assert files["stats"].read_text() == '{"precious": 1}'


def test_a_live_port_in_use_is_exit_2_and_leaves_no_recording(tmp_path, capsys):
    taken = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    port, record = taken.getsockname()[1], tmp_path / "live.mcap"
    try:
        args = ["run", "--sitl", "--scenario", "tiny", "--policy", "greedy", "--live", "--live-port", str(port)]
        line = _in_process(args + ["--record", str(record)], capsys)
    finally:
        taken.close()
    assert f"--live-port {port}: tcp 127.0.0.1:{port} is taken" in line
    assert not record.exists()


@pytest.mark.parametrize(
    "args",
    [
        ["run", "--sitl", "--scenario", "tiny", "--record", "{missing}/x.mcap"],
        ["sitl", "--scenario", "tiny", "--stats", "{missing}/stats.json"],
    ],
)
def test_no_folder_is_made_for_a_file_the_user_names(tmp_path, args, capsys):
    missing = tmp_path / "no" / "such"
    line = _in_process([a.replace("{missing}", str(missing)) for a in args], capsys)
    assert f"its folder {missing} does not exist" in line
    assert not (tmp_path / "no").exists()


def test_an_empty_existing_folder_is_a_fine_train_out(tmp_path):
    from controller.cli.checks import UsageProblem, train_out

    assert train_out(tmp_path, resume=False) == tmp_path
    (tmp_path / "scalars.csv").write_text("episodes\n")
    with pytest.raises(UsageProblem, match="--resume"):
        train_out(tmp_path, resume=False)


# -- scenario files ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "body, fragment",
    [
        ("[zone]\norigin_alt_m = nan\n", "zone.origin_alt_m = NaN: Input should be a finite number"),
        ("[zone]\nwidth_m = inf\n", "zone.width_m = Infinity: Input should be a finite number"),
        ("[zone]\norigin_alt_m = -20000.0\n", "zone.origin_alt_m = -20000.0"),
        ("[zone]\nheight_m = 1e9\n", "zone.height_m"),
        ("[uav]\ntx_power_w = [0.01, inf]\n", "uav.tx_power_w = [0.01, Infinity]: element 1"),
        ("[uav]\nbattery_wh = -inf\n", "uav.battery_wh"),
        ("[channel]\nnoise_dbm = nan\n", "channel.noise_dbm"),
        ("[airship]\nposition_m = [100.0, 100.0, nan]\n", "airship.position_m"),
        ("[ger]\ncount = 10000\n", "ger.count = 10000: Input should be less than or equal to 1000"),
        ("[obstacles]\ncount = 100000\n", "obstacles.count"),
        ("[subareas]\ncount = 5000\n", "subareas.count"),
    ],
)
def test_scenario_validate_refuses_non_finite_and_out_of_range(tmp_path, body, fragment, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(body)
    line = _in_process(["scenario", "validate", str(path)], capsys)
    assert line.startswith(f"rescue-ctl: {path}: ") and fragment in line, line


def test_every_preset_is_still_valid():
    from sitl.model.scenario import PRESETS, load

    for name in PRESETS:
        load(name)


# -- run: the SITL child's own error ------------------------------------------------------------


def test_a_sitl_child_that_exits_ends_the_flight_at_once():
    """`run --sitl` used to wait out MAVSDK's 30 s discovery and report "found UAVs []"; now the
    child's exit cancels the flight, and its error line is the run's error."""
    from controller.live.runner import _SitlExited, _unless_sitl_exits

    child = subprocess.Popen([sys.executable, "-c", "import sys; sys.exit(2)"])

    async def flight():
        await asyncio.sleep(120)

    t0 = time.monotonic()
    with pytest.raises(_SitlExited):
        asyncio.run(_unless_sitl_exits(flight(), child))
    assert child.returncode == 2
    assert time.monotonic() - t0 < 60  # far from the flight's 120 s; bounded loosely for a busy machine


@pytest.mark.slow
@pytest.mark.interop
def test_run_reports_the_sitl_childs_own_error(tmp_path):
    """A SITL child that refuses its command line (here a scenario path it cannot read, while the
    parent holds the resolved scenario) ends the run with the child's one line, not with MAVSDK's
    discovery time-out; nothing was heard or sent, so no stub recording is left."""
    from ports import free_port_block

    from controller.live.runner import RunOptions, run_episode
    from controller.policy.registry import resolve_policy
    from sitl.model.scenario import load

    scn = load("tiny")
    record = tmp_path / "run.mcap"
    options = RunOptions(
        scn,
        str(tmp_path / "gone.toml"),
        lambda: resolve_policy("greedy", scn, 0),
        "greedy",
        record,
        seed=0,
        slots=1,
        base_port=free_port_block(above=scn.uav.count, below=10),
    )
    res = run_episode(options, log=lambda m: None)
    assert res.error.startswith("the SITL exited with code 2: rescue-ctl: scenario "), res.error
    assert "gone.toml': no such file" in res.error and "MAVSDK found" not in res.error
    assert res.record is None and not record.exists()


def test_the_sitl_childs_end_is_named_by_its_signal_or_its_last_error_line():
    from controller.live.runner import sitl_exit

    banner = "pybullet build time: Jan  1 2026 00:00:00\n"
    assert sitl_exit(-9, banner) == "the SITL was killed by SIGKILL"
    assert (
        sitl_exit(2, "rescue-ctl: no such scenario\n" + banner)
        == "the SITL exited with code 2: rescue-ctl: no such scenario"
    )
    assert sitl_exit(1, banner) == "the SITL exited with code 1"


def test_a_taken_px4_link_port_says_what_frees_it(capsys):
    """With PX4 the UAV links are PX4's own ports: the advice is to free the port, not to move it."""
    from px4_build import px4_build

    build = px4_build()
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        taken.bind(("127.0.0.1", 14540))
    except OSError:
        taken.close()
        pytest.skip("udp 14540 is in use here already")
    try:
        args = ["run", "--sitl", "--autopilot", "px4", "--px4", str(build), "--scenario", "px4-tiny"]
        line = _in_process(args + ["--policy", "greedy"], capsys)
    finally:
        taken.close()
    assert "udp 127.0.0.1:14540, uav0's link, is taken" in line
    assert "PX4 SITL instance i always sends to 14540 + i" in line and "--base-port" not in line
