"""Layer 3, the experiments: the paper's §VI figures (SPEC §12), `rescue-ctl experiment fig5 … fig10`,
and their runs spread over Ray. It may import the decision, policy and learning layers.

Each figure trains and evaluates for real and writes `figN.png`, `figN.csv`
(one row per seed, seeds and evaluation seeds recorded) and `figN.md` (the
table, mean and 95 % interval). Intervals are Student-t over seeds (each seed
contributes the mean over its evaluation episodes); with a single seed the
interval falls back to the one over that seed's evaluation episodes, and the
table says which. Every figure puts the heuristics and the oracle (SPEC §11)
beside HG-MADDPG, MADDPG and MAPPO.

Training seed s trains on the worlds of seed s; evaluation runs on the
held-out worlds of seed `EVAL_SEED_OFFSET + s`, the same episodes for every
method. Training runs are kept under `out/runs/` keyed by everything that
determines them (scenario values, algorithm, resolved learner config, seed,
episodes, worlds, checkpoints, code version), so figures that need the same
run (fig5's base runs, fig6's default points, fig8/fig9's sweeps) train it
once per output folder.

Modules: `runs` (budgets, sweeps, the run cache), `report` (statistics over
seeds, CSV/markdown/PNG writers), `curves` (fig5, fig6), `sweeps` (fig7,
fig8), `groups` (fig9), `trajectories` (fig10), `figures` (`run_experiment`, one
figure end to end), `plan` (a figure's runs listed ahead for Ray), `distributed`
(those runs as Ray tasks).
"""
