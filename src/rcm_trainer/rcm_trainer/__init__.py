"""Offline trainer for RCM + SIL: critic pre-training, SL, RL, SIL, evaluation and ablations."""
