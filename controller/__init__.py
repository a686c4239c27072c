"""The controller: the decision path (SPEC §7–§9), baselines, learned policies, evaluation, the
live MAVLink controller and the CLI.

`decision` (SlotContext, the Policy interface, `decide`), `areas` (S24), `observation` (S25–S26),
`queues` (S20–S23), `baselines` (heuristics and the oracle), `learned` (checkpoints → policies),
`registry` (policy names → policies), `env` / `pz_env` (the MDP), `evaluate`, `train`, `telemetry`
(MAVLink → WorldView), `live` (LiveController), `runner` (`rescue-ctl run`), `bench`, `cli`.
"""
