"""Checks of the command line's values where they enter (DESIGN.md: command-line contract).

Every check raises `UsageProblem` (or typer's `BadParameter` from an option callback), which
the CLI turns into one line on stderr and exit code 2, before anything is started or written.
Paths are checked by doing what the command would do first (creating the output folder), so
that a folder the system refuses (`/proc/nope`) is refused here, not in a traceback later.
"""

from __future__ import annotations

import math
import os
import re
import socket
from pathlib import Path
from typing import Optional

import typer


class UsageProblem(ValueError):
    """A user's mistake on the command line (exit 2)."""


def positive(name: str, value: int) -> int:
    if value < 1:
        raise UsageProblem(f"{name} = {value}: must be ≥ 1")
    return value


# -- option callbacks: typer calls them while parsing, so they run before the command --------


def finite(value: float) -> float:
    """A float option that must be a finite number (NaN and inf are refused)."""
    if value is not None and not math.isfinite(value):
        raise typer.BadParameter(f"{value}: must be a finite number")
    return value


def finite_positive(value: float) -> float:
    """A float option that must be finite and > 0 (a rate, a speed-up)."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise typer.BadParameter(f"{value}: must be a finite number > 0")
    return value


SEED = {"min": 0}
"""typer.Option settings of a seed: numpy's SeedSequence takes non-negative integers only."""
PORT = {"min": 1, "max": 65535}
"""typer.Option settings of a UDP/TCP port."""


# -- addresses ----------------------------------------------------------------------------


def host_port(flag: str, value: str) -> tuple[str, int] | None:
    """HOST:PORT (or none) with a host that resolves to an IPv4 address."""
    if value.lower() == "none":
        return None
    host, _, port = value.rpartition(":")
    if not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise UsageProblem(f"{flag} = {value!r}: expected HOST:PORT (e.g. 127.0.0.1:14550) or none")
    try:
        socket.getaddrinfo(host, int(port), socket.AF_INET, socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError):
        raise UsageProblem(f"{flag} = {value!r}: host {host!r} is not an IPv4 address or a known name") from None
    return host, int(port)


def bind_host(value: str, flag: str = "--bind") -> str:
    """An IPv4 address of this machine to bind sockets to (0.0.0.0: every interface)."""
    value = "127.0.0.1" if value == "localhost" else value
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind((value, 0))
    except (OSError, UnicodeError, OverflowError):
        raise UsageProblem(f"{flag} = {value!r}: not an IPv4 address of this machine") from None
    return value


def connect_address(value: str) -> tuple[str, int]:
    """HOST and PORT of `run --connect udpin://HOST:PORT`: the controller's links listen on HOST, which
    must be an IPv4 address of this machine (0.0.0.0: every interface, for vehicles on a network)."""
    m = re.fullmatch(r"udpin://([^:]+):(\d+)", value)
    if m is None or not 1 <= int(m.group(2)) <= 65535:
        raise UsageProblem(f"--connect = {value!r}: expected udpin://HOST:PORT, e.g. udpin://127.0.0.1:14540")
    try:
        host = bind_host(m.group(1))
    except UsageProblem:
        raise UsageProblem(
            f"--connect = {value!r}: {m.group(1)!r} is not an IPv4 address of this machine, "
            "so the controller cannot listen there"
        ) from None
    return host, int(m.group(2))


def base_port_room(base_port: int, uavs: int, gcs: Optional[tuple] = None) -> int:
    """The run's port plan (`mavlink_bridge.contract.port_plan`) fits in 1024…65535 and stays off the
    ground-station port."""
    from mavlink_bridge.contract import port_plan

    plan = port_plan(base_port, uavs)
    if not (1024 <= min(plan.values()) and max(plan.values()) <= 65535):
        raise UsageProblem(
            f"--base-port = {base_port}: its ports {min(plan.values())}…{max(plan.values())} "
            "(docs/mavlink.md, Ports) must lie in 1024…65535"
        )
    if gcs is not None and gcs[0] in ("127.0.0.1", "localhost", "0.0.0.0"):
        clash = [name for name, port in plan.items() if port == gcs[1]]
        if clash:
            raise UsageProblem(
                f"--base-port = {base_port}: {clash[0]}'s port {gcs[1]} is the ground-station "
                "port (--gcs); choose another base port"
            )
    return base_port


def ports_free(base_port: int, uavs: int, host: str = "127.0.0.1", px4: bool = False) -> None:
    """Every UDP port the controller listens on is free on `host`; else exit 2 naming the first taken
    and what frees it. `px4`: the UAV links are PX4's own fixed ports, which no option moves."""
    from mavlink_bridge.contract import port_plan

    for name, port in port_plan(base_port, uavs).items():
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind((host, port))
        except OSError as exc:
            fix = (
                "PX4 SITL instance i always sends to 14540 + i, so stop what holds it "
                f"(`ss -uapn 'sport = :{port}'` names it: another run or a ground station)"
                if px4
                else "another run or ground station uses it; choose another --base-port"
            )
            raise UsageProblem(f"udp {host}:{port}, {name}'s link, is taken ({exc.strerror}): {fix}") from None
        finally:
            s.close()


def link_faults(loss: float, dup: float, reorder: float, seed: int):
    """--link-loss/--link-dup/--link-reorder, each in [0, 1): the SITL's bad radio, or None."""
    from sitl.services.faults import LinkFaultSpec

    for name, v in (("--link-loss", loss), ("--link-dup", dup), ("--link-reorder", reorder)):
        if not (math.isfinite(v) and 0.0 <= v < 1.0):
            raise UsageProblem(f"{name} = {v}: a probability per datagram, in [0, 1)")
    spec = LinkFaultSpec(loss, dup, reorder, seed)
    return spec if spec.active else None


def failures(specs: list[str], uav_count: int, slots: int) -> dict[int, int]:
    """--fail uavN@slotK (N 0-based, as the status table names UAVs) → {N: K}; K must be one of the
    `slots` slots flown (a fault after the last would never happen)."""
    out = {}
    for spec in specs:
        m = re.fullmatch(r"uav(\d+)@slot(\d+)", spec.strip())
        if not m:
            raise UsageProblem(f"--fail = {spec!r}: expected uavN@slotK, e.g. uav1@slot2")
        u, k = int(m.group(1)), int(m.group(2))
        if u >= uav_count:
            raise UsageProblem(f"--fail = {spec!r}: the scenario has uav0…uav{uav_count - 1}")
        if k >= slots:
            raise UsageProblem(
                f"--fail = {spec!r}: the run flies slots 0…{slots - 1}, so this fault would never happen"
            )
        out[u] = k
    return out


# -- files and folders ----------------------------------------------------------------------


def _reason(exc: OSError) -> str:
    return exc.strerror or type(exc).__name__


def out_dir(flag: str, path: Path, given: Path | None = None, create: bool = True) -> Path:
    """`path` as an output folder: created (with its parents) if missing, and writable.
    `given`: the file the user named, when `path` is its folder. `create=False`: the same check,
    and the folders it made are removed again."""
    where = f"{flag} = {path}: " if given is None else f"{flag} = {given}: its folder {path} "
    made = [p for p in (path, *path.absolute().parents) if not p.exists()]
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise UsageProblem(where + "exists and is not a folder") from None
    except OSError as exc:
        raise UsageProblem(where + f"cannot be created ({_reason(exc)})") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise UsageProblem(where + "is not writable")
    if not create:  # it can be made: unmake what was made here
        for p in made:
            p.rmdir()
    return path


def new_file(flag: str, path: Path, what: str = "files", make_folder: bool = False) -> Path:
    """`path` as a file to create: it must not exist, and its folder must exist and be writable.
    `make_folder`: the folder is the product's own default (logs/), created if missing; a folder
    the user named is never created for a file."""
    if path.exists() or path.is_symlink():
        raise UsageProblem(f"{flag} = {path}: already exists; {what} are never overwritten, give a new name")
    if not make_folder and not path.parent.exists():
        raise UsageProblem(f"{flag} = {path}: its folder {path.parent} does not exist; make it first or name another")
    out_dir(flag, path.parent, given=path)
    return path


def tcp_port_free(flag: str, host: str, port: int) -> int:
    """A TCP port the command will listen on (`--live-port`) is free on `host`; else exit 2 naming it."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        s.bind((host, port))
    except OSError as exc:
        raise UsageProblem(f"{flag} {port}: tcp {host}:{port} is taken ({exc.strerror}); give another {flag}") from None
    finally:
        s.close()
    return port


TRAIN_OUTPUTS = ("checkpoint.pt", "policy.pt", "policy-pretrained.pt", "scalars.csv")
"""What `train` writes into --out."""


def train_out(out: Path, resume: bool) -> Path:
    """--out of `train`: a new or empty folder, or one holding a run to continue with --resume."""
    if resume:
        if not (out / "checkpoint.pt").is_file():
            raise UsageProblem(f"--resume: no checkpoint at {out / 'checkpoint.pt'}")
        return out
    out_dir("--out", out)
    held = [name for name in TRAIN_OUTPUTS if (out / name).exists()]
    if held:
        raise UsageProblem(
            f"--out = {out}: already holds {', '.join(held)}; add --resume to continue that run, or give a new --out"
        )
    return out


FIGURE_SUFFIXES = (".png", ".csv", ".md")
"""What `experiment` writes per figure: figN.png, figN.csv, figN.md."""


def experiment_out(out: Path, figs, overwrite: bool) -> Path:
    """--out of `experiment`: its figure files are replaced only with --overwrite (the cache of
    training runs under out/runs/ is reused either way: that is what it is for)."""
    return output_folder(out, [f"{fig}{suffix}" for fig in figs for suffix in FIGURE_SUFFIXES], overwrite)


def output_folder(out: Path, names, overwrite: bool, create: bool = True) -> Path:
    """--out of a command that writes the files `names` there: a file already there is replaced
    only with --overwrite. `create=False` checks the folder could be made, and leaves it unmade
    (for a command that may still refuse before writing anything)."""
    out_dir("--out", out, create=create)
    held = [name for name in names if (out / name).exists()]
    if held and not overwrite:
        shown = ", ".join(held[:3]) + (f" and {len(held) - 3} more" if len(held) > 3 else "")
        raise UsageProblem(
            f"--out = {out}: already holds {shown}; add --overwrite to replace them, or give a new --out"
        )
    return out


# -- MAVLink signing ------------------------------------------------------------------


def signing(secret: Optional[str]) -> Optional[bytes]:
    from mavlink_bridge.signing import signing_key

    if secret is None:
        return None
    if not secret.strip():
        raise UsageProblem("--signing-key: empty; give a passphrase or 64 hex digits")
    return signing_key(secret)
