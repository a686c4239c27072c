"""Fig. 7's panel (d) alone at the full budget: the V sweep on `tight-energy` for every method.

`rescue-ctl experiment fig7` runs four panels; panel (d) alone trains the three paper-faithful
learners per V (2000 episodes of 20 slots, 3 seeds) and evaluates every method on 200 held-out
episodes per seed. This runs that panel by itself, with the same code and run cache as the
experiment (only the panel list is narrowed), and writes fig7.png, fig7.csv and fig7.md under --out.

    .venv/bin/python research/fig7_tight.py --out runs/fig7-tight [--ray]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from controller.experiments.figures import run_experiment
from controller.experiments.runs import PANELS, TIGHT_LATENCY_WEIGHT

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--out", type=Path, default=Path("runs/fig7-tight"))
ap.add_argument("--seeds", type=int, default=3)
ap.add_argument("--ray", action="store_const", const="local", default=None, help="on a local Ray")
a = ap.parse_args()
PANELS["fig7"] = (TIGHT_LATENCY_WEIGHT,)
run_experiment("fig7", a.out, seeds=a.seeds, ray=a.ray)
