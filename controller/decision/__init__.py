"""Layer 0, the decision: one slot's maths, from the queues to the decoded action (SPEC §7–§9).

`queues` (S20–S23, the Lyapunov energy queues and the slot's cost), `areas` (S24, the Hungarian
assignment of subareas), `observation` (S25 observations, S26 actions and their layout), `slot`
(`SlotContext`, the `Policy` interface, `decide`: S24 → S25 → policy → S26) and `env` (the
episode on the slot model, vectorised over worlds: the decisions carried slot to slot). It
imports the slot-level world (`sitl.model`) and nothing else of the controller.
"""
