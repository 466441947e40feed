"""bcpo-cli: train, store and report contextual-RL experiments (BCPO and its seven baselines)."""

__version__ = "0.1.0"
