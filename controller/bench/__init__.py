"""Layer 4, the benchmarks: `rescue-ctl bench`'s figures, each a ratio against an anchor of the same run.

`figures` measures the slot model, the decision, the learned actors and a live run. It may import
every layer below the command line.
"""
