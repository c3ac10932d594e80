"""`eval.py compare --render K`: videos of the first K instances under every strategy, one per
strategy and one side by side, as MP4 and GIF (frames and overlays: `bcp_jax.video`)."""

from __future__ import annotations

import os
import time
from collections.abc import Sequence

import numpy as np

from bcp_jax.eval.config import EvalConfig
from bcp_jax.eval.registry import Strategy, first_chunk
from bcp_jax.eval.strategy_rollout import make_strategy_rollout


def trace_positions(states) -> dict:
    """What a video replays: positions per control step (the rollout's `trace_fn`)."""
    return {"qpos": states.data.qpos, "mocap_pos": states.data.mocap_pos, "mocap_quat": states.data.mocap_quat}


def episode_trace(task: str, strategy: str, out: dict, i: int):
    """Episode `i` of a traced rollout's host output as an `EpisodeTrace` (its executed steps only)."""
    from envs_mjx.render import EpisodeTrace

    trace = out["trace"]
    steps = np.flatnonzero(np.asarray(trace.executed[i], bool))  # control-step slots the env applied
    states = {k: np.asarray(v[i]) for k, v in trace.states.items()}
    return EpisodeTrace.from_padded(
        task, strategy,
        **{k: np.concatenate([v[:1], v[steps + 1]]) for k, v in states.items()},
        replan=np.asarray(trace.replan[i])[steps], horizon=np.asarray(trace.horizon[i])[steps],
        chunk_index=np.asarray(trace.chunk_index[i])[steps], success=out["success"][i], executed_steps=len(steps))


def render_task(env, policy, strategies: Sequence[Strategy], candidates, keys, cfg: EvalConfig,
                task: str) -> list[dict]:
    """Videos of the first `cfg.render.episodes` instances in `<cfg.out>/videos/`; returns one
    entry per instance (success and replans by strategy, the files written).

    The episodes run as their own small traced batch (positions per step, pulled to the host
    once), on the same instances as the evaluation; with a sampling base the chunks drawn differ
    from the evaluation's (the noise is drawn per batch)."""
    import jax

    from bcp_jax.video import write_episode_videos

    n = cfg.render.episodes
    traces = {}
    for strategy in strategies:
        tic = time.time()
        first = first_chunk(strategy)
        run = make_strategy_rollout(env, policy.apply, policy.params, strategy, candidates, phase_values=[first],
                                    trace_fn=trace_positions)
        out = jax.device_get(run(keys[:n], np.full(n, first, np.int32)))
        traces[strategy.name] = [episode_trace(task, strategy.name, out, i) for i in range(n)]
        print(f"  {task:14s} {strategy.name:24s} {n} traced episode(s) ({time.time() - tic:.0f}s)", flush=True)
    video_dir = os.path.join(cfg.out, "videos")
    made = []
    r = cfg.render
    for i in range(n):
        episode = [traces[s.name][i] for s in strategies]
        files = write_episode_videos(video_dir, env.mj_model, episode, stem=f"{task}_ep{i}", width=r.width,
                                     height=r.height, gif_width=r.gif_width, gif_height=r.gif_height,
                                     timeline_steps=env.episode_length)
        made.append({"instance": i,
                     "success": {t.strategy: t.success for t in episode},
                     "replans": {t.strategy: int(t.replan.sum()) for t in episode},
                     "files": sorted(os.path.relpath(p, cfg.out) for p in files.values())})
    print(f"  {task:14s} videos: {', '.join(f for m in made for f in m['files'] if f.endswith('.gif'))}", flush=True)
    return made
