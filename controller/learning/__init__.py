"""Layer 2, learning on the slot model: evaluation, training and the environments learners see.

`evaluate` (a policy rolled out over episodes, with 95 % intervals), `train` (HG-MADDPG, MADDPG
and MAPPO on the vectorised episode, resumable checkpoints), `episodes` (one training iteration
of each kind of learner), `recipe` (a shipped checkpoint's training, rerun), `pz_env` (the
PettingZoo wrapper). It may import the decision and policy layers.
"""
