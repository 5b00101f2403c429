"""qd: an experiment runner for modular (Q-decomposition) reinforcement learning in Doom."""

__version__ = "0.1.0"
