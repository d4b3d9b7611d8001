"""sprl: curriculum reinforcement learning (self-paced RL and baselines)."""

__version__ = "0.1.0"
