"""Base policies: BC loss falls, output shapes, determinism, export round trip, manifest checks,
demo format, checkpoint resume, and (if envs_mjx is there) a tiny real demo collection.

Tiny nets and synthetic observations shaped as in docs/INTERFACES.md; compiled things are shared
through session-scoped fixtures.
"""
from __future__ import annotations

import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcp_jax.base import demos as demos_lib
from bcp_jax.base.config import BaseTrainConfig, DemoConfig, ModelConfig, OptimConfig, load_base_config
from bcp_jax.base.export import load_policy
from bcp_jax.base.protocol import PolicySpec, check_spec_matches, validate_policy
from bcp_jax.base.trainer import export_trained, train_base

H, D_A, P, K, D_O = 50, 5, 12, 4, 8
TASKS = ("task_a", "task_b")


def synthetic_task(rng, task_id, m):
    """Observations shaped like envs_mjx's; chunks = straight lines from the gripper to object 0."""
    proprio = rng.normal(0, 0.1, (m, P)).astype(np.float32)
    objects = rng.normal(0, 0.1, (m, K, D_O)).astype(np.float32)
    mask = np.zeros((m, K), bool)
    mask[:, : 2 + task_id] = True
    objects[~mask] = 0.0
    otype = np.where(mask, np.arange(1, K + 1)[None], 0).astype(np.int32)
    s = np.linspace(0, 1, H, dtype=np.float32)[None, :, None]
    start = np.concatenate([proprio[:, :3], np.zeros((m, 1), np.float32), np.zeros((m, 1), np.float32)], -1)
    goal = np.concatenate([objects[:, 0, :3], np.zeros((m, 1), np.float32), np.full((m, 1), task_id, np.float32)], -1)
    actions = (start[:, None] * (1 - s) + goal[:, None] * s).astype(np.float32)
    obs = {"proprio": proprio, "objects": objects, "object_type": otype, "object_mask": mask,
           "task_id": np.full((m,), task_id, np.int32)}
    return {"obs": obs, "actions": actions, "episode": np.arange(m, dtype=np.int32) // 20,
            "step": np.arange(m, dtype=np.int32) % 20, "expert_success_rate": 1.0, "num_episodes": m // 20,
            "task_id": task_id}


@pytest.fixture(scope="session")
def demo_dir(tmp_path_factory):
    d = str(tmp_path_factory.mktemp("demos"))
    rng = np.random.default_rng(0)
    man = {"format": demos_lib.FORMAT, "horizon": H, "action_dim": D_A, "setting": "clean", "tasks": {},
           "config": {}, "versions": demos_lib.versions()}
    for i, t in enumerate(TASKS):
        data = synthetic_task(rng, i, 192)
        man["tasks"][t] = demos_lib.save_task_demos(d, t, data)
        man["obs_shapes"] = {k: {"shape": list(v.shape[1:]), "dtype": v.dtype.name} for k, v in data["obs"].items()}
    demos_lib.atomic_write_json(os.path.join(d, demos_lib.MANIFEST), man)
    return d


@pytest.fixture(scope="session")
def demos(demo_dir):
    return demos_lib.load_demos(demo_dir, TASKS, horizon=H)


def tiny_cfg(kind, out_dir, steps=160):
    return BaseTrainConfig(
        model=ModelConfig(kind=kind, horizon=H, width=32, heads=2, encoder_layers=1, decoder_layers=1),
        demos=DemoConfig(tasks=TASKS),
        optim=OptimConfig(lr=2e-3, warmup_steps=20, batch_size=32, steps=steps),
        out_dir=out_dir, log_every=40, checkpoint_every=80, max_to_keep=2).validate()


@pytest.fixture(scope="session")
def trained(demos, tmp_path_factory):
    out = {}
    for kind in ("flow", "act"):
        cfg = tiny_cfg(kind, str(tmp_path_factory.mktemp(f"run_{kind}")))
        out[kind] = (cfg, train_base(cfg, demos))
    return out


@pytest.fixture(scope="session")
def exported(trained, demos, tmp_path_factory):
    out = {}
    for kind, (cfg, result) in trained.items():
        d = str(tmp_path_factory.mktemp(f"export_{kind}"))
        export_trained(cfg, result, demos, d)
        out[kind] = d
    return out


@pytest.fixture(scope="session")
def jitted(trained):
    return {kind: jax.jit(result.model.policy_fn) for kind, (_, result) in trained.items()}


def obs_batch(demos, idx):
    return {k: jnp.asarray(v[idx]) for k, v in demos.obs.items()}


@pytest.mark.parametrize("kind", ["flow", "act"])
def test_bc_loss_falls(trained, kind):
    _, result = trained[kind]
    losses = [h["loss"] for h in result.history]
    assert len(losses) == 4 and all(np.isfinite(losses))
    assert losses[-1] < 0.6 * losses[0], losses


@pytest.mark.parametrize("kind", ["flow", "act"])
def test_output_shapes_and_protocol(trained, jitted, demos, kind):
    _, result = trained[kind]
    spec = result.spec
    assert spec.output_shapes() == {"actions": (H, D_A), "velocity": (H, D_A), "tokens": (K + 2, 32)}
    validate_policy(result.model.policy_fn, result.params, spec)
    out = jitted[kind](result.params, obs_batch(demos, np.arange(3)), jax.random.key(0))
    assert out["actions"].shape == (3, H, D_A) and out["velocity"].shape == (3, H, D_A)
    assert out["tokens"].shape == (3, K + 2, 32)
    # padded object tokens are zero (task_a has 2 real objects of 4)
    np.testing.assert_array_equal(np.asarray(out["tokens"][:, 3:5]), 0.0)
    if kind == "act":
        np.testing.assert_array_equal(np.asarray(out["velocity"]), 0.0)
    else:
        assert float(jnp.abs(out["velocity"]).max()) > 0


def test_same_key_same_output(trained, jitted, demos):
    _, result = trained["flow"]
    f = jitted["flow"]
    obs = obs_batch(demos, np.arange(3))
    a = f(result.params, obs, jax.random.key(7))
    b = f(result.params, obs, jax.random.key(7))
    c = f(result.params, obs, jax.random.key(8))
    for k in a:
        np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]))
    assert not np.allclose(np.asarray(a["actions"]), np.asarray(c["actions"]))


@pytest.mark.parametrize("kind", ["flow", "act"])
def test_export_round_trip(trained, jitted, exported, demos, kind):
    _, result = trained[kind]
    policy = load_policy(exported[kind], expect={"horizon": H, "action_dim": D_A, "tasks": list(TASKS)})
    assert policy.spec == result.spec
    key = jax.random.key(3)
    for idx in (np.arange(3), np.arange(200, 205)):  # two batch sizes: the batch dim is symbolic
        obs = obs_batch(demos, idx)
        ref = jitted[kind](result.params, obs, key)
        got = jax.jit(policy.apply)(policy.params, obs, key)
        for k in ref:
            np.testing.assert_allclose(np.asarray(got[k]), np.asarray(ref[k]), rtol=1e-5, atol=1e-5)
    man = json.load(open(os.path.join(exported[kind], "manifest.json")))
    assert man["platforms"] == ["cpu", "cuda"] and man["spec"]["kind"] == kind


def test_loaded_artifact_refuses_mismatch(exported):
    with pytest.raises(ValueError, match=r"horizon: .* has 50, expected 10"):
        load_policy(exported["flow"], expect={"horizon": 10})
    other_task = {"proprio": jax.ShapeDtypeStruct((P + 1,), jnp.float32),
                  "objects": jax.ShapeDtypeStruct((K, D_O), jnp.float32)}
    with pytest.raises(ValueError, match=r"obs_shapes\['proprio'\].*\[12\].*expected.*\[13\]"):
        load_policy(exported["flow"], expect={"obs_shapes": other_task})
    with pytest.raises(ValueError, match="missing \\['lift_cube'\\]"):
        load_policy(exported["act"], expect={"tasks": ["lift_cube"]})
    policy = load_policy(exported["flow"])
    bad_obs = {k: jnp.zeros((2,) + tuple(s), d) for k, (s, d) in policy.spec.obs_shapes.items()}
    bad_obs["objects"] = jnp.zeros((2, K + 1, D_O), jnp.float32)
    with pytest.raises(ValueError, match=r"observation\['objects'\] has shape \(2, 5, 8\), expected"):
        policy.apply({}, bad_obs, jax.random.key(0))


def test_retarget_stablehlo_keeps_outputs(exported, demos, tmp_path):
    """Artifacts are written for STABLEHLO_TARGET (older jax can read them); retargeting an
    artifact to an older StableHLO keeps its outputs bit for bit."""
    import shutil

    from bcp_jax.base.export import STABLEHLO_TARGET, _version, retarget_artifact

    man = json.load(open(os.path.join(exported["act"], "manifest.json")))
    assert _version(man["stablehlo"]) <= _version(STABLEHLO_TARGET)
    d = str(tmp_path / "act")
    shutil.copytree(exported["act"], d)
    obs, key = obs_batch(demos, np.arange(3)), jax.random.key(4)
    before = load_policy(d).apply({}, obs, key)
    man = retarget_artifact(d, "1.13.7")  # older than what this jax writes: a real re-serialization
    assert man["stablehlo"] == "1.13.7" and man["retargeted"]["target"] == "1.13.7"
    after = load_policy(d).apply({}, obs, key)  # sha256 updated with the blob
    for k in before:
        np.testing.assert_array_equal(np.asarray(after[k]), np.asarray(before[k]))


def test_unreadable_artifact_names_both_versions(exported, tmp_path):
    """A blob whose StableHLO this jax cannot read is refused at load time with both versions."""
    import hashlib
    import shutil

    d = str(tmp_path / "flow")
    shutil.copytree(exported["flow"], d)
    exp = jax.export.deserialize(bytearray(open(os.path.join(d, "policy.jaxexport"), "rb").read()))
    broken = dataclasses.replace(exp, mlir_module_serialized=b"ML\xefR not stablehlo")
    blob = bytes(broken.serialize())
    open(os.path.join(d, "policy.jaxexport"), "wb").write(blob)
    man = json.load(open(os.path.join(d, "manifest.json")))
    man.update(sha256=hashlib.sha256(blob).hexdigest(), versions={**man["versions"], "jax": "9.9.9"})
    json.dump(man, open(os.path.join(d, "manifest.json"), "w"))
    with pytest.raises(ValueError, match=r"cannot read the artifact \(exported with jax 9\.9\.9"):
        load_policy(d)


def test_user_policy_protocol_check():
    spec = PolicySpec(horizon=H, action_dim=D_A, velocity_dim=D_A, num_tokens=3, token_dim=8,
                      obs_shapes={"proprio": ((P,), "float32")})

    def good(params, obs, key):
        b = obs["proprio"].shape[0]
        return {"actions": jnp.zeros((b, H, D_A)), "velocity": jnp.zeros((b, H, D_A)), "tokens": jnp.zeros((b, 3, 8))}

    def bad(params, obs, key):
        out = good(params, obs, key)
        return {**out, "actions": out["actions"][:, :10]}

    validate_policy(good, {}, spec)
    with pytest.raises(ValueError, match=r"'actions' has shape \(2, 10, 5\), expected"):
        validate_policy(bad, {}, spec)
    with pytest.raises(ValueError, match="token_dim: policy has 8, expected 16"):
        check_spec_matches(spec, {"token_dim": 16})


def test_vmappable_exported(exported, demos):
    from bcp_jax.base.export import vmappable

    policy = load_policy(exported["flow"])
    fn = vmappable(policy)
    obs = obs_batch(demos, np.arange(4))
    out = jax.jit(jax.vmap(fn, in_axes=(0, None)))(obs, jax.random.key(5))
    ref = policy.apply({}, obs, jax.random.key(5))
    for k in ref:
        np.testing.assert_allclose(np.asarray(out[k]), np.asarray(ref[k]), rtol=1e-5, atol=1e-5)


def test_demo_format(demo_dir, demos):
    assert demos.actions.shape == (384, H, D_A) and demos.obs["objects"].shape == (384, K, D_O)
    with np.load(os.path.join(demo_dir, "task_a.npz"), allow_pickle=False) as z:
        assert sorted(z.files) == sorted(["actions", "episode", "step"] + [f"obs.{k}" for k in demos.obs])
    with pytest.raises(ValueError, match="horizon 50, expected 10"):
        demos_lib.load_demos(demo_dir, TASKS, horizon=10)
    with pytest.raises(ValueError, match="expected also \\['nope'\\]"):
        demos_lib.load_demos(demo_dir, ["nope"])


def test_same_seed_same_numbers_and_resume(trained, demos, tmp_path):
    cfg, result = trained["act"]
    again = train_base(dataclasses.replace(cfg, out_dir=str(tmp_path)), demos)
    assert again.history == result.history  # same config + seed -> same numbers on the CPU
    longer = dataclasses.replace(cfg, out_dir=str(tmp_path), optim=dataclasses.replace(cfg.optim, steps=200))
    resumed = train_base(longer, demos)  # resumes from the step-160 checkpoint
    steps = [h["step"] for h in resumed.history]
    assert steps[:4] == [h["step"] for h in result.history] and steps[-1] == 200


def test_collect_real_demos(tmp_path):
    import envs_mjx

    task = envs_mjx.list_tasks()[0]
    cfg = DemoConfig(tasks=(task,), episodes_per_task=2, batch_envs=2, record_every=25, replan_every=10,
                     only_success=False, dir=str(tmp_path))
    man = demos_lib.collect_demos(cfg, horizon=H)["clean"]
    d = demos_lib.load_demos(cfg.setting_dir("clean"), [task], horizon=H, setting="clean")
    n = man["tasks"][task]["num_pairs"]
    assert n == d.actions.shape[0] and n >= 2 and d.actions.shape[1:] == (H, D_A)
    assert np.all(np.isfinite(d.actions)) and np.all(d.obs["task_id"] == envs_mjx.list_tasks().index(task))
    with pytest.raises(ValueError, match="setting 'clean', expected 'randomized'"):
        demos_lib.load_demos(cfg.setting_dir("clean"), [task], setting="randomized")


def _synthetic_setting_dir(root, setting, m, seed):
    d = os.path.join(root, setting)
    os.makedirs(d)
    rng = np.random.default_rng(seed)
    man = {"format": demos_lib.FORMAT, "horizon": H, "action_dim": D_A, "setting": setting, "tasks": {},
           "config": {}, "versions": demos_lib.versions()}
    for i, t in enumerate(TASKS):
        data = synthetic_task(rng, i, m)
        man["tasks"][t] = demos_lib.save_task_demos(d, t, data)
        man["obs_shapes"] = {k: {"shape": list(v.shape[1:]), "dtype": v.dtype.name} for k, v in data["obs"].items()}
    demos_lib.atomic_write_json(os.path.join(d, demos_lib.MANIFEST), man)


def test_setting_mix_batches_and_manifest(tmp_path):
    """Two settings of very different sizes: every BC batch holds the configured share of each,
    and the export records the mix (manifest) and the settings (spec)."""
    from bcp_jax.base import bc
    from bcp_jax.base.trainer import batch_strata

    root = str(tmp_path / "demos")
    _synthetic_setting_dir(root, "clean", 192, 0)
    _synthetic_setting_dir(root, "randomized", 40, 1)
    cfg = dataclasses.replace(tiny_cfg("act", str(tmp_path / "run"), steps=40),
                              demos=DemoConfig(tasks=TASKS, settings=("clean", "randomized"),
                                               setting_weights=(0.75, 0.25), dir=root)).validate()
    mix = demos_lib.load_demo_mix(cfg.demos, TASKS, horizon=H)
    assert mix.actions.shape[0] == 2 * 192 + 2 * 40 and mix.setting_ranges() == ((0, 384), (384, 80))
    strata = batch_strata(cfg, mix)
    assert strata == ((0, 384, 24), (384, 80, 8))  # batch 32 at 0.75 / 0.25
    idx = np.asarray(jax.jit(lambda k: bc.sample_batch_indices(k, 464, 32, strata))(jax.random.key(0)))
    assert idx.shape == (32,) and np.all(idx[:24] < 384) and np.all((idx[24:] >= 384) & (idx[24:] < 464))
    result = train_base(cfg, mix)
    assert np.isfinite(result.history[-1]["loss"]) and result.spec.settings == ("clean", "randomized")
    man = export_trained(cfg, result, mix, str(tmp_path / "export"))
    assert man["spec"]["settings"] == ["clean", "randomized"]
    assert man["train"]["demo_mix"]["pairs_per_batch"] == {"clean": 24, "randomized": 8}
    assert sorted(man["train"]["demos"]) == ["clean", "randomized"]
    assert man["train"]["demos"]["randomized"]["task_a"]["num_pairs"] == 40


def test_setting_config_errors():
    from bcp_jax.config import ConfigError

    with pytest.raises(ConfigError, match="demos.settings"):
        BaseTrainConfig(demos=DemoConfig(settings=("clean", "moon"))).validate()
    with pytest.raises(ConfigError, match="demos.setting_weights.*sum to 1"):
        BaseTrainConfig(demos=DemoConfig(settings=("clean", "randomized"), setting_weights=(0.5, 0.6))).validate()
    with pytest.raises(ConfigError, match="one weight per entry"):
        BaseTrainConfig(demos=DemoConfig(settings=("clean", "randomized"), setting_weights=(1.0,))).validate()
    with pytest.raises(ConfigError, match=r"unknown config key demos.setting \(did you mean demos.settings\?\);"):
        load_base_config(None, ["demos.setting=clean"])


def test_manifest_merge_keeps_other_tasks(tmp_path):
    """Collectors of different tasks into one dir (e.g. parallel processes) each add their task."""
    import multiprocessing as mp

    base = {"format": demos_lib.FORMAT, "horizon": H, "action_dim": D_A, "setting": "clean",
            "obs_shapes": {}, "config": {}, "versions": {}}
    with mp.get_context("spawn").Pool(3) as pool:
        pool.starmap(demos_lib.merge_manifest_entry,
                     [(str(tmp_path), base, f"task{i}", {"file": f"task{i}.npz"}) for i in range(6)])
    assert sorted(demos_lib.read_manifest(str(tmp_path))["tasks"]) == [f"task{i}" for i in range(6)]
    other = demos_lib.merge_manifest_entry(str(tmp_path), {**base, "horizon": H + 1}, "new", {"file": "new.npz"})
    assert list(other["tasks"]) == ["new"] and other["horizon"] == H + 1  # another horizon replaces


@pytest.mark.parametrize("name", ["flow", "act"])
def test_shipped_bases_load_and_run(name):
    """A fresh clone can use the shipped defaults: checksum, manifest vs envs_mjx, output shapes."""
    import envs_mjx

    policy = load_policy(name, expect={"horizon": H, "action_dim": envs_mjx.ACTION_DIM,
                                       "obs_shapes": envs_mjx.OBS_SPEC, "tasks": list(envs_mjx.list_tasks())})
    obs = {k: jnp.zeros((2, *v.shape), v.dtype) for k, v in envs_mjx.OBS_SPEC.items()}
    out = jax.jit(policy.apply)(policy.params, obs, jax.random.key(0))
    assert out["actions"].shape == (2, H, envs_mjx.ACTION_DIM)
    assert out["tokens"].shape == (2, policy.spec.num_tokens, policy.spec.token_dim)
    assert all(bool(jnp.all(jnp.isfinite(v))) for v in out.values())


def test_time_limit_stops_with_a_checkpoint_and_resumes(trained, demos, tmp_path):
    import time

    cfg, result = trained["act"]
    cfg = dataclasses.replace(cfg, out_dir=str(tmp_path))
    stopped = train_base(cfg, demos, deadline=time.time() - 1.0)  # past already: one chunk, then stop
    assert [h["step"] for h in stopped.history] == [cfg.log_every]
    assert os.path.isdir(os.path.join(str(tmp_path), "checkpoints", str(cfg.log_every)))
    resumed = train_base(cfg, demos)
    assert resumed.history == result.history  # same numbers as the uninterrupted run
