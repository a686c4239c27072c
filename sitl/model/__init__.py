"""The slot-level world of SPEC §1–§6, vectorised over a batch of worlds.

`scenario` (configuration), `geometry` (grid, solids, paths), `channel`, `latency`,
`energy` (one function per equation), `offload` (the serving node, the airship
fallback and its n_g shares), `legs` (leg planning, S19 segment centres),
`view` (what the controller sees), `world` (the worlds and `evaluate_slot`),
`geodesy` (local ENU ↔ WGS-84).
"""
