"""Dataset summary (the `ombrl data info` card): sizes, episode returns and D4RL normalized scores."""

from __future__ import annotations

from ombrl.data.transitions import Transitions
from ombrl.envs import EnvSpec


def summarize(t: Transitions, env: EnvSpec) -> dict:
    """Plain-number summary of a dataset; returns count every episode, including cut ones."""
    returns = t.episode_returns()
    scores = env.normalized_score(returns)
    return {
        "env": env.gym_id,
        "layout": t.meta.get("layout", "memory"),
        "transitions": len(t),
        "episodes": t.n_episodes,
        "terminals": int(t.terminals.sum()),
        "timeouts": int(t.timeouts.sum()),
        "mean_episode_length": float(t.episode_lengths().mean()),
        "return_mean": float(returns.mean()),
        "return_min": float(returns.min()),
        "return_max": float(returns.max()),
        "normalized_score_mean": float(scores.mean()),
        "normalized_score_min": float(scores.min()),
        "normalized_score_max": float(scores.max()),
        "obs_dim": t.obs_dim,
        "action_dim": t.action_dim,
    }
