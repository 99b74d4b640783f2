"""MOPO: SAC on uncertainty-penalized model rollouts."""
