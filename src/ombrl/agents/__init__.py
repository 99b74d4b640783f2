"""Agents: jitted SAC and its online trainer."""
