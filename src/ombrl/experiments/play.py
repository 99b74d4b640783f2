"""Stage: a saved agent -> episodes in the real env (returns, normalized score) -> optionally a video.

An agent is a MOPO run folder (its best or last actor), an online behavior run's actor, or a shipped
behavior policy (`ombrl/policies/<env>/<level>.msgpack`). Videos render offscreen with MuJoCo's EGL (or
OSMesa) backend: GIF through Pillow, MP4 through imageio-ffmpeg when installed.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ombrl.agents.io import batch_policy, load_actor
from ombrl.envs import EnvSpec, get_env_spec, guess_env_spec
from ombrl.errors import ConfigError, DatasetError
from ombrl.evaluation import evaluate_policy
from ombrl.runs.files import BEST_ACTOR, LAST_ACTOR, RUN, read_json, read_record


def resolve_agent(agent: Path, which: str = "best") -> tuple[Path, str | None]:
    """(actor file, env name if recorded) of a run folder or an actor file."""
    agent = Path(agent)
    if agent.is_dir():
        file = {"best": BEST_ACTOR, "last": LAST_ACTOR}[which].path(agent)
        if not file.is_file():
            raise DatasetError(f"{agent} holds no {which} actor ({file.name})",
                               "pass a MOPO run folder, or an actor .msgpack file")
        return file, (read_record(agent, RUN) or {}).get("env")
    return agent, (read_json(agent.with_suffix(".json")) or {}).get("env")


def render_video(spec: EnvSpec, policy, path: Path, seed: int, max_steps: int = 300, size: int = 240,
                 every: int = 2) -> int:
    """Render one episode (at most `max_steps` steps, every `every`-th frame) to a GIF or MP4; returns the
    frame count."""
    os.environ.setdefault("MUJOCO_GL", "egl")

    if path.suffix.lower() not in (".gif", ".mp4"):
        raise ConfigError(f"unknown video format {path.suffix!r}", "name the file .gif or .mp4")
    try:
        env = spec.make(render_mode="rgb_array", width=size, height=size,
                        camera_name="track")  # the assets' centre-of-mass camera; the default one stays put
        obs, _ = env.reset(seed=seed)
        frames = [env.render()]
    except Exception as e:  # no OpenGL context: MuJoCo raises from deep inside its renderer
        raise ConfigError(f"offscreen rendering is not available here ({type(e).__name__}: {e})",
                          "install an EGL or OSMesa library (Debian: libegl1, or libosmesa6 with "
                          "MUJOCO_GL=osmesa) or leave out --video") from None
    for t in range(max_steps):
        obs, _, term, trunc, _ = env.step(np.asarray(policy(obs[None]))[0])
        if t % every == every - 1:
            frames.append(env.render())
        if term or trunc:
            break
    env.close()
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=40 * every, loop=0)
    else:
        try:
            import imageio.v2 as imageio
        except ImportError:
            raise ConfigError("MP4 needs imageio with ffmpeg", "pip install imageio imageio-ffmpeg, or write "
                              "a .gif") from None
        imageio.mimwrite(path, frames, fps=25 // every)
    return len(frames)


def play(agent: Path, episodes: int = 10, seed: int = 0, env: str | None = None, which: str = "best",
         video: Path | None = None, video_steps: int = 300) -> dict:
    """Evaluate a saved agent's deterministic policy for `episodes` episodes in the real env (and render one,
    at most `video_steps` steps of it, to `video`); returns per-episode returns and lengths, the mean and its
    D4RL normalized score."""
    if episodes < 1:
        raise ConfigError(f"--episodes must be >= 1, got {episodes}")
    if video_steps < 1:
        raise ConfigError(f"--video-steps must be >= 1, got {video_steps}")
    file, recorded_env = resolve_agent(agent, which)
    sac, actor, meta = load_actor(file)
    name = env or recorded_env
    spec = get_env_spec(name) if name else guess_env_spec(sac.obs_dim, sac.action_dim, str(file))
    if spec is None:
        raise ConfigError(f"cannot tell which environment {file} acts in", "pass --env hopper|walker2d|...")
    if (spec.obs_dim, spec.action_dim) != (sac.obs_dim, sac.action_dim):
        raise ConfigError(f"the agent acts on obs dim {sac.obs_dim} / action dim {sac.action_dim}, but "
                          f"{spec.name} has {spec.obs_dim} / {spec.action_dim}", "pass the right --env")
    rets, lengths = evaluate_policy(spec, batch_policy(sac, actor, True), episodes, seed=seed,
                                    with_lengths=True)
    out = {"agent": str(file), "env": spec.name, "seed": seed, "returns": rets.tolist(),
           "lengths": lengths.tolist(), "return_mean": float(rets.mean()),
           "normalized": float(spec.normalized_score(rets.mean())), "recorded": meta.get("return_mean")}
    if video is not None:
        out["video"] = str(video)
        out["frames"] = render_video(spec, batch_policy(sac, actor, True), Path(video), seed,
                                     max_steps=video_steps)
    return out
