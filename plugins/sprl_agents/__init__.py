"""Built-in sprl agents (stable-baselines3 PPO and SAC)."""
