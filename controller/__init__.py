"""The controller: the decision path (SPEC §7–§9), policies, learning and evaluation, the paper's
experiments, the live MAVLink controller, the benchmarks and the command line.

It is built in layers, each a subpackage; a module may import modules of its own subpackage and
of the layers below its own, never above or beside (`tests/test_layout.py` checks every import,
function-level ones included, and that no import cycle exists):

    0  decision      the slot's maths: queues (S20–S23), areas (S24), observation (S25–S26), the
                     decision pipeline and the `Policy` interface, the vectorised episode
    1  policy        names and checkpoints → policies: heuristics, oracle, learned actors
    2  learning      evaluation and training on the slot model, recipes, the PettingZoo wrapper
    2  live          the live run over MAVLink: controller, telemetry, liveness, PX4, the runner
    3  experiments   the paper's figures and sweeps, and their runs on Ray
    4  bench         `rescue-ctl bench`'s measurements
    5  cli           `rescue-ctl`, one module per command group

Outside the controller, every layer may import `sitl` (the SITL and its slot-level world
`sitl.model`), `mavlink_bridge` and `policies`, none of which imports the controller.
"""
