"""Layer 1, the policies: names and checkpoint paths → policies that act on a `SlotContext`.

`names` (what a name stands for, checked without loading anything: the command line's view),
`algorithms` (the one table of learned algorithms, torch-free), `baselines` (the heuristics and
the per-slot oracle, SPEC §11), `learners` (each algorithm's learner built and acting; torch),
`learned` (checkpoints → policies) and `registry` (a name → a policy, for every command). It
may import the decision layer.
"""
