"""Torch networks and learners: the diffusion actor (`diffusion`), MADDPG and HG-MADDPG
(`maddpg`), MAPPO (`mappo`), their shared networks (`nets`), prioritised replay (`replay`) and
checkpoint files (`checkpoint`). The shipped checkpoints are in `checkpoints/`, the recipes
that trained them in `recipes/`. Imports nothing from the rest of the project."""
