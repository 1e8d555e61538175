"""Learners: the policies, PPO and parameter-space search (ARS), and the training loop."""
