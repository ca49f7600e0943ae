"""Second-order MAML-TRPO for Stable-Baselines3."""
