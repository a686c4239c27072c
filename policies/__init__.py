"""Torch networks and learners: diffusion actor, MADDPG/HG-MADDPG, MAPPO (issue 3; empty so far)."""
