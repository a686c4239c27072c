"""Checkpoint files: a learner's state plus metadata (algorithm, scenario digest, seed, code version, metrics).

Written atomically (a temporary file, then rename) and read with
`torch.load(weights_only=True)`, so a checkpoint is data, never code. Anything
unreadable or of the wrong shape raises `CheckpointError` (the CLI exits 2).
"""

from __future__ import annotations

import os
import subprocess
from importlib import metadata
from pathlib import Path

FORMAT = "rescue-ctl/checkpoint/1"
FULL_KEYS = ("world_rngs", "torch_rng")
"""What a checkpoint to resume training holds besides the learner (`controller/learning/train.py` · `_save`)."""


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: corrupt, foreign, or for another scenario shape."""


def code_version() -> str:
    """The package version, plus the git commit when run from a checkout."""
    try:
        version = metadata.version("rescue-ctl")
    except metadata.PackageNotFoundError:
        version = "unknown"
    try:
        here = Path(__file__).resolve().parent
        commit = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return f"{version}+{commit}" if commit else version


def save(path: str | Path, meta: dict, state: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    import torch  # here, not at the top: the CLI starts without torch

    torch.save({"format": FORMAT, "meta": meta, "state": state}, tmp)
    os.replace(tmp, path)


def load(path: str | Path, full: bool = False) -> tuple[dict, dict]:
    """(meta, state) of a checkpoint file. The state must hold a learner with its settings, and
    with `full` (to resume training) the RNG states of `controller/learning/train.py` as well."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint '{path}': no such file")
    import torch

    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds for a damaged file
        raise CheckpointError(f"checkpoint '{path}': unreadable ({type(exc).__name__})") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint '{path}': not a rescue-ctl checkpoint")
    meta, state = blob.get("meta"), blob.get("state")
    if not isinstance(meta, dict) or not isinstance(state, dict):
        raise CheckpointError(f"checkpoint '{path}': damaged (its meta and state are not tables)")
    learner = state.get("learner")
    if not isinstance(learner, dict) or not isinstance(learner.get("config"), dict):
        raise CheckpointError(f"checkpoint '{path}': holds no learner state with its settings (empty or partial)")
    missing = [k for k in FULL_KEYS if k not in state] if full else []
    if missing:
        raise CheckpointError(
            f"checkpoint '{path}': holds no {', '.join(missing)}; it is a policy file, not a checkpoint to resume"
        )
    return meta, state


def check_shape(meta: dict, path: str | Path, agents: int, obs_dim: int, k_max: int, hint: str = "") -> None:
    """The checkpoint's networks must fit the scenario's U, observation and action sizes.
    `hint` names policies that would serve the scenario (added to the message)."""
    shape = meta.get("shape", {})
    want = {"agents": agents, "obs_dim": obs_dim, "k_max": k_max}
    for key, value in want.items():
        if shape.get(key) != value:
            raise CheckpointError(
                f"checkpoint '{path}': trained for {key} = {shape.get(key)} "
                f"(scenario '{meta.get('scenario')}'), this scenario has {value}" + (f"; use {hint}" if hint else "")
            )


def check_layout(meta: dict, path: str | Path, layout: tuple[int, ...], hint: str = "") -> None:
    """A shared actor serves any U and K_max, but only observations of its layout (own features,
    features per GER slot, index of the validity flag); `hint` as in `check_shape`."""
    have = meta.get("shape", {}).get("layout")
    if have is None or tuple(have) != tuple(layout):
        raise CheckpointError(
            f"checkpoint '{path}': its actor reads observations of layout {have}, this code's are "
            f"{tuple(layout)}" + (f"; use {hint}" if hint else "")
        )
