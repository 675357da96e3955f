"""Residual RL: the Gymnasium environment over the grasp skill, PPO training, checkpoints."""
