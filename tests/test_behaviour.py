"""Behaviour pinned by stored outputs: the slot model's figures and the live decisions.

`tests/golden/` holds what the code produced when these outputs were pinned:
`rescue-ctl evaluate --json` of every policy on `paper-fig9` and `default` (20 episodes,
seed 5), and `rescue-ctl run --sitl --json --policy greedy --seed 1 --speedup 200` (the
decisions of each slot and the slot model's run of the same episode). A refactor that
changes any of them changes behaviour.

The slot model is deterministic, so the heuristics' figures must agree bit for bit. The
learned policies' agree to 1e-6 relative, every count and decision exactly: torch's float
kernels round differently on different CPUs (the goldens, written on another machine, differ
from an AMD EPYC with AVX-512 by at most 6e-10 relative for HG-MADDPG and MADDPG, 1e-8 for
MAPPO, and nowhere in a count), and a changed decision moves a mean far more. The live run's
decisions (areas, targets, shares) must be identical; its latencies and energies come
from a SITL whose physics runs on wall-clock ticks, so they agree to 1e-4 relative
(two runs of the same commit differ from the seventh digit on, more on a loaded machine).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from ports import free_port_block

from controller.learning.evaluate import evaluate
from sitl.model.scenario import load

GOLDEN = Path(__file__).parent / "golden"
POLICIES = ("local", "random", "nearest", "greedy", "oracle", "hg-maddpg", "maddpg", "mappo")
SCENARIOS = ("paper-fig9", "default")


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("policy", POLICIES)
def test_evaluate_matches_the_stored_report(scenario, policy):
    expected = json.loads((GOLDEN / f"evaluate-{scenario}-{policy}.json").read_text())
    report = json.loads(json.dumps(evaluate(load(scenario), policy, episodes=20, seed=5)))
    if policy in LEARNED:
        assert _differences(report, expected, LEARNED_REL) == []
    else:
        assert report == expected


LEARNED = ("hg-maddpg", "maddpg", "mappo")
LEARNED_REL = 1e-6  # see the module docstring: the CPU's rounding, not behaviour


def _differences(got, want, rel: float, path: str = "") -> list[str]:
    """Where `got` and `want` (JSON values) differ: floats by more than `rel` relative, anything else at all."""
    if isinstance(got, dict) and isinstance(want, dict):
        if got.keys() != want.keys():
            return [f"{path}: keys {sorted(got)} != {sorted(want)}"]
        return [d for k in got for d in _differences(got[k], want[k], rel, f"{path}/{k}")]
    if isinstance(got, list) and isinstance(want, list):
        if len(got) != len(want):
            return [f"{path}: {len(got)} items != {len(want)}"]
        return [d for i, (g, w) in enumerate(zip(got, want)) for d in _differences(g, w, rel, f"{path}[{i}]")]
    if isinstance(got, float) and isinstance(want, float):
        return [] if math.isclose(got, want, rel_tol=rel) else [f"{path}: {got!r} != {want!r}"]
    return [] if type(got) is type(want) and got == want else [f"{path}: {got!r} != {want!r}"]


DECISION_KEYS = ("slot", "areas", "target", "target_name", "local_share", "alive")
OUTCOME_KEYS = ("latency_s", "energy_wh", "queue_wh")


@pytest.mark.slow
@pytest.mark.interop
def test_live_run_makes_the_stored_decisions(tmp_path):
    expected = json.loads((GOLDEN / "run-greedy-seed1.json").read_text())
    base = free_port_block(above=4, below=10)
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "controller.cli",
            "run",
            "--sitl",
            "--json",
            "--policy",
            "greedy",
            "--seed",
            "1",
            "--speedup",
            "200",
            "--base-port",
            str(base),
            "--gcs",
            "none",
            "--record",
            str(tmp_path / "run.mcap"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout)
    assert out["slot_model"] == expected["slot_model"]
    slots = out["summary"]["slots"]
    assert len(slots) == len(expected["slots"])
    for got, want in zip(slots, expected["slots"]):
        assert {k: got[k] for k in DECISION_KEYS} == {k: want[k] for k in DECISION_KEYS}
        assert got["success"] == want["success"]
        for k in OUTCOME_KEYS:
            assert got[k] == pytest.approx(want[k], rel=1e-4, abs=1e-9), (got["slot"], k)
