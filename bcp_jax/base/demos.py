"""Scripted-expert demonstrations: batched, jitted collection and the on-disk format.

Collection (per task and setting): ``batch_envs`` episodes are rolled out in one jitted,
vmapped ``lax.scan`` over the episode. At every control step the expert plans a chunk of ``H``
(``Env.expert_chunk_from_state``); every ``record_every``
steps the pair (noisy observation, expert chunk of ``H`` from that step) is recorded. The recorded
chunk is planned from the true state (``expert_reads="true"``: the policy learns what a
well-informed expert would do) or from the recorded noisy observation (``"noisy"``: the policy
imitates the expert chunker). The arm executes the true-state expert's plan open loop, re-planning
every ``replan_every`` steps (random phase per episode), so the visited states look like those of
a chunked policy and the episodes succeed. Steps after the episode ended are not recorded. With ``only_success`` only
episodes the expert finished are kept.

Several settings: ``DemoConfig.settings`` names them; setting ``s`` is collected into and loaded
from ``<dir>/<s>/`` (``DemoConfig.setting_dir``), one self-contained directory each.
``load_demo_mix`` loads every setting into one ``DemoSet`` whose ``setting`` array says which
setting each pair came from; BC batches then hold a fixed number of pairs of each setting
(``bcp_jax.base.config.setting_batch_counts``).

On-disk format (one setting's directory; no pickle anywhere, read with ``np.load(allow_pickle=False)``):

  ``<task>.npz`` arrays, ``M`` = recorded pairs of the task:
    ``obs.proprio``     (M, P)      float32
    ``obs.objects``     (M, K, D_o) float32
    ``obs.object_type`` (M, K)      int32
    ``obs.object_mask`` (M, K)      bool
    ``obs.task_id``     (M,)        int32
    ``actions``         (M, H, d_a) float32   expert chunk from that step (absolute targets)
    ``episode``         (M,)        int32     episode index within the task
    ``step``            (M,)        int32     control step of the observation
  ``manifest.json``: ``{"format": "bcp_jax.demos/1", "horizon", "action_dim", "setting",
    "obs_shapes": {key: {"shape", "dtype"}}, "tasks": {task: {"file", "sha256", "num_pairs",
    "num_episodes", "expert_success_rate", "task_id"}}, "config": {...}, "versions": {...}}``.
Files are written to a temporary name and renamed (atomic); ``load_demos`` checks the manifest
(format, horizon, shapes, checksums) and refuses a mismatch naming both values.
"""
from __future__ import annotations

import dataclasses
import json
import os
import tempfile
import time
from typing import Callable, Mapping, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from bcp_jax.base.config import DemoConfig
from bcp_jax.base.protocol import OBS_KEYS
from bcp_jax.io import atomic_write_bytes, atomic_write_json, sha256_file, versions

FORMAT = "bcp_jax.demos/1"
MANIFEST = "manifest.json"


class DemoSet(NamedTuple):
    """Demos in memory: ``obs`` dict of (M, ...) arrays, ``actions (M, H, d_a)``, the manifest.

    ``setting (M,) int32``: index into ``manifest["settings"]`` of the setting each pair came from;
    the pairs of one setting are contiguous, in that order.
    """

    obs: dict[str, np.ndarray]
    actions: np.ndarray
    episode: np.ndarray
    step: np.ndarray
    manifest: dict
    setting: np.ndarray | None = None

    @property
    def settings(self) -> tuple[str, ...]:
        """The settings of the pairs: a mix's ``manifest["settings"]``, else its directory's one."""
        return tuple(self.manifest.get("settings") or [self.manifest.get("setting", "clean")])

    def pairs_per_setting(self) -> dict[str, int]:
        """Number of pairs of each setting, in order."""
        return {s: count for s, (_, count) in zip(self.settings, self.setting_ranges())}

    def setting_ranges(self) -> tuple[tuple[int, int], ...]:
        """``(start, count)`` of each setting's pairs, in the order of ``manifest["settings"]``."""
        if self.setting is None:
            return ((0, int(self.actions.shape[0])),)
        n = len(self.manifest["settings"])
        counts = np.bincount(self.setting, minlength=n)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        if not np.array_equal(self.setting, np.repeat(np.arange(n), counts)):
            raise ValueError("DemoSet.setting must list each setting's pairs contiguously, in manifest order")
        return tuple((int(a), int(c)) for a, c in zip(starts, counts))


def make_collect_fn(env, horizon: int, batch_envs: int, record_every: int, replan_every: int,
                    label_noisy: bool = False):
    """Jitted ``collect(key) -> dict`` rolling out ``batch_envs`` expert episodes of ``env``.

    The executed plan always comes from the true state (successful, clean trajectories); the
    recorded label is the expert chunk planned from the true state (``label_noisy=False``) or from
    the recorded noisy observation (``label_noisy=True``: the policy then imitates the expert
    chunker, a deterministic function of what it sees).
    Returns arrays with leading ``(T_rec, batch_envs)``: ``obs`` dict, ``actions (.., H, d_a)``,
    ``valid`` (recorded before the episode ended), ``step``; plus ``success (batch_envs,)``.
    """
    T = env.episode_length
    n_rec = -(-T // record_every)

    def one_step(carry, t):
        state, plan, since, offset, key = carry
        key, k_exp = jax.random.split(key)
        fresh = env.expert_chunk_from_state(state, k_exp, horizon, noisy=False)  # (H, d_a), true state
        label = env.expert_chunk_from_state(state, k_exp, horizon, noisy=True) if label_noisy else fresh
        replan = (t == 0) | ((t + offset) % replan_every == 0) | (since >= horizon)
        plan = jnp.where(replan, fresh, plan)
        since = jnp.where(replan, 0, since)
        record = {"obs": state.obs, "actions": label, "valid": state.done < 0.5, "step": state.info["step"]}
        state = env.step(state, plan[since])
        return (state, plan, since + 1, offset, key), record

    def episode(key):
        k_reset, k_off, k_loop = jax.random.split(key, 3)
        state = env.reset(k_reset)
        offset = jax.random.randint(k_off, (), 0, replan_every)
        plan = jnp.zeros((horizon, env.action_size), jnp.float32)
        carry = (state, plan, jnp.zeros((), jnp.int32), offset, k_loop)

        def rec_block(carry, i):
            carry, recs = jax.lax.scan(one_step, carry, i * record_every + jnp.arange(record_every))
            return carry, jax.tree.map(lambda x: x[0], recs)

        carry, recs = jax.lax.scan(rec_block, carry, jnp.arange(n_rec))
        return recs, carry[0].metrics["success"]

    @jax.jit
    def collect(key):
        recs, success = jax.vmap(episode)(jax.random.split(key, batch_envs))
        recs = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), recs)  # (T_rec, B, ...)
        return {**recs, "success": success}

    return collect


def collect_task(task: str, cfg: DemoConfig, horizon: int, progress: Callable[[str], None] | None = None,
                 setting: str | None = None) -> dict:
    """Collect ``cfg.episodes_per_task`` expert episodes of ``task`` in ``setting`` (default: the
    first of ``cfg.settings``); returns numpy arrays (M, ...)."""
    import envs_mjx

    setting = setting or cfg.settings[0]
    env = envs_mjx.make(task, setting)
    collect = make_collect_fn(env, horizon, cfg.batch_envs, cfg.record_every, cfg.replan_every,
                              label_noisy=cfg.expert_reads == "noisy")
    key = jax.random.fold_in(jax.random.PRNGKey(cfg.seed), envs_mjx.list_tasks().index(task))
    if setting != "clean":  # other instances per setting; clean keeps the keys it always had
        key = jax.random.fold_in(key, 1 + sorted(envs_mjx.SETTINGS).index(setting))
    n_batches = -(-cfg.episodes_per_task // cfg.batch_envs)
    parts, successes = [], []
    for b in range(n_batches):
        t0 = time.time()
        out = jax.device_get(collect(jax.random.fold_in(key, b)))
        n_take = min(cfg.batch_envs, cfg.episodes_per_task - b * cfg.batch_envs)
        succ = out["success"][:n_take] > 0.5
        successes.append(succ)
        keep_ep = succ if cfg.only_success else np.ones_like(succ)
        valid = out["valid"][:, :n_take] & keep_ep[None, :]            # (T_rec, n_take)
        ep_ids = b * cfg.batch_envs + np.arange(n_take)
        ei, ti = np.nonzero(valid.T)                                    # episode-major order
        pick = lambda x: x[:, :n_take][ti, ei]                          # arrays are (T_rec, B, ...)
        parts.append({
            "obs": {k: pick(out["obs"][k]) for k in OBS_KEYS},
            "actions": pick(out["actions"]),
            "episode": ep_ids[ei].astype(np.int32),
            "step": pick(out["step"]).astype(np.int32),
        })
        if progress:
            progress(f"{task} ({setting}): batch {b + 1}/{n_batches}, expert success {succ.mean():.2f}, "
                     f"{valid.sum()} pairs, {time.time() - t0:.1f}s")
    succ_all = np.concatenate(successes)
    data = {
        "obs": {k: np.concatenate([p["obs"][k] for p in parts]) for k in OBS_KEYS},
        "actions": np.concatenate([p["actions"] for p in parts]).astype(np.float32),
        "episode": np.concatenate([p["episode"] for p in parts]),
        "step": np.concatenate([p["step"] for p in parts]),
        "expert_success_rate": float(succ_all.mean()),
        "num_episodes": int(succ_all.sum() if cfg.only_success else succ_all.size),
        "task_id": int(envs_mjx.list_tasks().index(task)),
    }
    return data


def save_task_demos(directory: str, task: str, data: dict) -> dict:
    """Write ``<directory>/<task>.npz`` atomically; return its manifest entry."""
    os.makedirs(directory, exist_ok=True)
    arrays = {f"obs.{k}": np.ascontiguousarray(v) for k, v in data["obs"].items()}
    arrays.update(actions=data["actions"], episode=data["episode"], step=data["step"])
    path = os.path.join(directory, f"{task}.npz")
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".tmp-{task}", suffix=".npz")
    with os.fdopen(fd, "wb") as f:
        np.savez(f, **arrays)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)
    return {"file": f"{task}.npz", "sha256": sha256_file(path), "num_pairs": int(data["actions"].shape[0]),
            "num_episodes": data["num_episodes"], "expert_success_rate": data["expert_success_rate"],
            "task_id": data["task_id"]}


def collect_demos(cfg: DemoConfig, horizon: int, progress: Callable[[str], None] | None = None) -> dict:
    """Collect and save demos of every task in ``cfg.tasks`` (all tasks if empty) in every setting
    of ``cfg.settings``; return ``{setting: manifest}``.

    Each finished task is merged into ``<cfg.setting_dir(s)>/manifest.json`` at once (resumable),
    under an exclusive lock, so several processes may collect different tasks into one directory.
    """
    tasks = cfg.task_names()
    manifests = {}
    for setting in cfg.settings:
        directory = cfg.setting_dir(setting)
        for task in tasks:
            data = collect_task(task, cfg, horizon, progress, setting=setting)
            entry = {**save_task_demos(directory, task, data), "config": dataclasses.asdict(cfg)}
            base = {"format": FORMAT, "horizon": horizon, "action_dim": int(data["actions"].shape[-1]),
                    "setting": setting,
                    "obs_shapes": {k: {"shape": list(v.shape[1:]), "dtype": v.dtype.name} for k, v in data["obs"].items()},
                    "config": dataclasses.asdict(cfg), "versions": versions()}
            manifests[setting] = merge_manifest_entry(directory, base, task, entry)
    return manifests


def merge_manifest_entry(directory: str, base: dict, task: str, entry: dict) -> dict:
    """Add ``task``'s entry to ``<directory>/manifest.json`` (read-modify-write under ``flock``).

    An existing manifest of another format or horizon is replaced by ``base``; otherwise its other
    tasks are kept (the lock makes concurrent collectors of different tasks safe).
    """
    import fcntl

    os.makedirs(directory, exist_ok=True)
    with open(os.path.join(directory, ".manifest.lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        man = read_manifest(directory)
        if (man is None or man.get("format") != FORMAT or man.get("horizon") != base["horizon"]
                or man.get("setting") != base["setting"]):
            man = {**base, "tasks": {}}
        man = {**man, "action_dim": base["action_dim"], "obs_shapes": base["obs_shapes"],
               "tasks": {**man["tasks"], task: entry}}
        atomic_write_json(os.path.join(directory, MANIFEST), man)
    return man


def read_manifest(directory: str) -> dict | None:
    path = os.path.join(directory, MANIFEST)
    if not os.path.isfile(path):
        return None
    with open(path) as f:
        return json.load(f)


def load_demos(directory: str, tasks: Sequence[str] | None = None, horizon: int | None = None,
               obs_shapes: Mapping[str, tuple] | None = None, setting: str | None = None) -> DemoSet:
    """Load demos of ``tasks`` (all in the manifest if None) and check them against expectations.

    Raises ``ValueError`` naming both values if the format, horizon, setting or observation shapes
    differ, a task is missing or a file's checksum does not match its manifest.
    """
    man = read_manifest(directory)
    if man is None:
        raise FileNotFoundError(f"no demo manifest {os.path.join(directory, MANIFEST)}")
    if man.get("format") != FORMAT:
        raise ValueError(f"demo format in {directory} is {man.get('format')!r}, expected {FORMAT!r}")
    if setting is not None and man.get("setting") != setting:
        raise ValueError(f"demos in {directory} are of setting {man.get('setting')!r}, expected {setting!r}")
    if horizon is not None and man["horizon"] != horizon:
        raise ValueError(f"demos in {directory} have horizon {man['horizon']}, expected {horizon}")
    if obs_shapes is not None:
        for k, (shape, dtype) in obs_shapes.items():
            got = man["obs_shapes"].get(k)
            if got is None or tuple(got["shape"]) != tuple(shape) or got["dtype"] != dtype:
                raise ValueError(f"demos in {directory}: obs {k!r} is {got}, expected shape {list(shape)} dtype {dtype}")
    tasks = list(tasks) if tasks else list(man["tasks"])
    missing = [t for t in tasks if t not in man["tasks"]]
    if missing:
        raise ValueError(f"demos in {directory} have tasks {sorted(man['tasks'])}, expected also {missing}")
    obs = {k: [] for k in OBS_KEYS}
    acts, eps, steps = [], [], []
    for t in tasks:
        entry = man["tasks"][t]
        path = os.path.join(directory, entry["file"])
        digest = sha256_file(path)
        if digest != entry["sha256"]:
            raise ValueError(f"{path}: sha256 {digest} does not match the manifest's {entry['sha256']}")
        with np.load(path, allow_pickle=False) as z:
            for k in OBS_KEYS:
                obs[k].append(z[f"obs.{k}"])
            acts.append(z["actions"])
            eps.append(z["episode"])
            steps.append(z["step"])
    man = {**man, "loaded_tasks": tasks}
    return DemoSet({k: np.concatenate(v) for k, v in obs.items()}, np.concatenate(acts),
                   np.concatenate(eps), np.concatenate(steps), man)


def load_demo_mix(cfg: DemoConfig, tasks: Sequence[str], horizon: int | None = None,
                  obs_shapes: Mapping[str, tuple] | None = None) -> DemoSet:
    """The demos of every setting of ``cfg.settings`` (each from ``cfg.setting_dir``) as one set.

    ``manifest``: ``settings``, ``setting_weights`` (batch shares), ``by_setting`` (each
    directory's manifest), ``loaded_tasks``, ``horizon``; ``setting`` marks each pair's setting.
    """
    parts = [load_demos(cfg.setting_dir(s), tasks, horizon=horizon, obs_shapes=obs_shapes, setting=s)
             for s in cfg.settings]
    manifest = {"format": FORMAT, "horizon": parts[0].manifest["horizon"], "settings": list(cfg.settings),
                "setting_weights": list(cfg.weights()), "loaded_tasks": list(tasks),
                "by_setting": {s: p.manifest for s, p in zip(cfg.settings, parts)}}
    setting = np.concatenate([np.full(len(p.actions), i, np.int32) for i, p in enumerate(parts)])
    return DemoSet({k: np.concatenate([p.obs[k] for p in parts]) for k in OBS_KEYS},
                   np.concatenate([p.actions for p in parts]), np.concatenate([p.episode for p in parts]),
                   np.concatenate([p.step for p in parts]), manifest, setting)


def make_relabel_fn(env, horizon: int):
    """Jitted ``relabel(obs (M,...), step (M,), true_chunk (M,H,d_a)) -> (chunk, mode)``.

    The expert chunker's plan from the recorded noisy observation (``Env.expert_chunk``, a pure
    function of observation, step and mode). The episode's mode is not recorded, so both modes are
    planned and the one closer to the recorded true-state chunk (planned with the episode's mode)
    is taken.
    """

    def one(obs, step, true_chunk):
        chunks = jnp.stack([env.expert_chunk(obs, step, jax.random.PRNGKey(0), horizon, mode=jnp.asarray(m, jnp.int32))
                            for m in (0, 1)])
        dist = jnp.mean(jnp.abs(chunks - true_chunk[None]), axis=(1, 2))
        mode = jnp.argmin(dist)
        return chunks[mode], mode

    return jax.jit(jax.vmap(one))


def relabel_demos(src: str, dst: str, horizon: int, tasks: Sequence[str] | None = None,
                  batch: int = 4096, progress: Callable[[str], None] | None = None) -> dict:
    """Copy demos ``src`` (``expert_reads="true"``) to ``dst`` with the expert chunker's labels
    (``expert_reads="noisy"``): same observations, chunks planned from the noisy observation."""
    import envs_mjx

    man = read_manifest(src)
    if man is None:
        raise FileNotFoundError(f"no demo manifest in {src}")
    tasks = list(tasks) if tasks else list(man["tasks"])
    new = {**man, "tasks": {}, "config": {**man["config"], "expert_reads": "noisy", "dir": dst,
                                          "relabelled_from": src}, "versions": versions()}
    for task in tasks:
        d = load_demos(src, [task], horizon=horizon)
        fn = make_relabel_fn(envs_mjx.make(task, man["setting"]), horizon)
        chunks = []
        for i in range(0, len(d.actions), batch):
            sl = slice(i, i + batch)
            n = len(d.actions[sl])
            pad = lambda x: np.concatenate([x, np.repeat(x[-1:], batch - n, 0)]) if n < batch else x
            c, _ = fn({k: jnp.asarray(pad(v[sl])) for k, v in d.obs.items()}, jnp.asarray(pad(d.step[sl])),
                      jnp.asarray(pad(d.actions[sl])))
            chunks.append(np.asarray(c)[:n])
        data = {"obs": d.obs, "actions": np.concatenate(chunks).astype(np.float32), "episode": d.episode,
                "step": d.step, "expert_success_rate": man["tasks"][task]["expert_success_rate"],
                "num_episodes": man["tasks"][task]["num_episodes"], "task_id": man["tasks"][task]["task_id"]}
        new["tasks"][task] = save_task_demos(dst, task, data)
        atomic_write_json(os.path.join(dst, MANIFEST), new)
        if progress:
            progress(f"{task}: relabelled {len(data['actions'])} pairs; mean |noisy - true| chunk difference "
                     f"{np.abs(data['actions'] - d.actions).mean():.4f}")
    return new
