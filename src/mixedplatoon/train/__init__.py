"""PPO training of control modules M_k (DPPO as in the paper, on SB3 over the batched env)."""

from mixedplatoon.train.presets import DEFAULT, PAPER, PRESETS, TrainPreset, get_preset

__all__ = ["DEFAULT", "PAPER", "PRESETS", "TrainPreset", "get_preset"]
