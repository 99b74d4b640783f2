"""`ombrl play`: a shipped policy's returns are reproducible for a seed, the CLI prints them, and a video is
written where an offscreen OpenGL backend exists (skipped, with the reason, where none does)."""

from __future__ import annotations

import os
import re

import pytest

from ombrl.behavior.named import POLICY_DIR
from ombrl.cli import main
from ombrl.errors import ConfigError
from ombrl.experiments.play import play, render_video

MEDIUM = POLICY_DIR / "hopper" / "medium.msgpack"


def _can_render() -> str | None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        import gymnasium as gym

        env = gym.make("Hopper-v5", render_mode="rgb_array", width=32, height=32)
        env.reset(seed=0)
        env.render()
        env.close()
    except Exception as e:
        return f"{type(e).__name__}: {e}"
    return None


def test_play_is_reproducible_and_refuses_bad_input(tmp_path):
    a = play(MEDIUM, episodes=2, seed=110_000)
    b = play(MEDIUM, episodes=2, seed=110_000)
    assert a["returns"] == b["returns"] and a["env"] == "hopper"
    # the policy was shipped at its evaluation (mean of 10 episodes, seed 10000 + step): same scale here
    assert a["return_mean"] == pytest.approx(a["recorded"], rel=0.1)
    with pytest.raises(ConfigError, match="obs dim 11"):
        play(MEDIUM, episodes=1, env="halfcheetah")
    with pytest.raises(ConfigError, match="episodes"):
        play(MEDIUM, episodes=0)
    with pytest.raises(ConfigError, match="--video-steps must be >= 1"):  # before any episode runs
        play(MEDIUM, episodes=1, video=tmp_path / "clip.gif", video_steps=0)


def test_play_returns_the_recorded_return():
    """The training run evaluated the expert on 10 episodes with seed 10000 + step; `play` with that seed runs
    the same protocol. Equal to the last digit on the machine that trained it; the tolerance allows other
    CPUs' float round-off, which 1000 steps of contact dynamics amplify."""
    import json

    expert = POLICY_DIR / "halfcheetah" / "expert.msgpack"
    recorded = json.loads(expert.with_suffix(".json").read_text())
    out = play(expert, episodes=10, seed=10_000 + recorded["step"])
    assert out["recorded"] == recorded["return_mean"]
    assert out["return_mean"] == pytest.approx(recorded["return_mean"], rel=0.01)
    assert out["normalized"] == pytest.approx(recorded["normalized"], abs=1.0)


def test_play_cli_and_video(tmp_path, capsys):
    reason = _can_render()
    video = tmp_path / "clip.gif"
    args = ["play", "--agent", str(MEDIUM), "--episodes", "1", "--seed", "3"]
    main(args + (["--video", str(video), "--video-steps", "40"] if reason is None else []))
    out = capsys.readouterr().out
    assert "D4RL normalized" in out and "recorded when saved" in out
    if reason is not None:
        pytest.skip(f"no offscreen rendering here ({reason}); the returns were checked")
    assert video.stat().st_size > 1000 and video.read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    from PIL import Image

    # --video-steps 40: the first frame and every 2nd step's (the medium agent hops on past step 40)
    assert re.search(r"\(21\s+frames\)", out) and Image.open(video).n_frames <= 21  # GIF merges repeats


def test_video_follows_a_running_agent(tmp_path):
    """The camera tracks the body: a HalfCheetah expert runs out of the env's default (static) view within
    a few dozen steps, after which every frame would be the same empty floor."""
    reason = _can_render()
    if reason is not None:
        pytest.skip(f"no offscreen rendering here ({reason})")
    from PIL import Image

    from ombrl.agents.io import batch_policy, load_actor
    from ombrl.envs import get_env_spec

    sac, actor, _ = load_actor(POLICY_DIR / "halfcheetah" / "expert.msgpack")
    video = tmp_path / "run.gif"
    policy = batch_policy(sac, actor, True)
    n = render_video(get_env_spec("halfcheetah"), policy, video, seed=0, max_steps=120, size=64)
    assert Image.open(video).n_frames == n  # no two consecutive frames identical (GIF merges those)
