"""The gantry arm env: model loading, ids, the observation and its noise model, reset and step.

`GantryEnv` implements `envs_mjx.env.Env` for a Cartesian gantry with a parallel gripper and a few
task objects; the tasks (`envs_mjx/tasks.py`) subclass it. MuJoCo ids are looked up once at
construction so traced code only indexes arrays (Playground's layout).

Per-env randomisation (static fixture poses, object mass and friction) lives in `state.info` and
replaces the matching `mjx.Model` fields inside `step`, so a vmapped step sees a batched model
(Playground's in_axes trick, done per env).
"""

from __future__ import annotations

import dataclasses
import os
from typing import ClassVar, Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs_mjx import expert
from envs_mjx.env import Env, EnvConfig, State

ASSETS = os.path.join(os.path.dirname(__file__), "assets")

# Observation layout, identical for every task (see docs/ENVS.md).
PROPRIO_DIM = 12  # tcp xyz (3), sin/cos yaw (2), finger opening (1), last action (5), time (1)
MAX_OBJECTS = 4  # object tokens (task objects first, then distractors, then padding)
OBJECT_DIM = 8  # noisy position (3), noisy yaw as sin, cos (2), half extents (3)
ACTION_DIM = 5  # absolute targets: x, y, z (m), yaw (rad), finger command in [0, 1]
FINGER_TRAVEL = 0.04  # finger slide range (m); command 1 drives both fingers fully closed

# Object type ids (0 = padding); shared by all tasks so one policy reads every task.
OBJECT_TYPES = {
    "cube": 1,
    "pad": 2,
    "base_cube": 3,
    "peg": 4,
    "socket": 5,
    "ball": 6,
    "basket": 7,
    "button_first": 8,
    "button_second": 9,
    "ring": 10,
    "post": 11,
    "distractor": 12,
}

ACTION_LOW = np.array([-0.45, -0.45, 0.016, -3.2, 0.0], np.float32)  # pads reach 1 cm below the table: they never collide with it
ACTION_HIGH = np.array([0.45, 0.45, 0.45, 3.2, 1.0], np.float32)


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
    """One observed object: MuJoCo body name, type id key, half extents for the token."""

    body: str
    kind: str
    size: tuple
    free: bool  # True: has a freejoint (pose set in qpos); False: static fixture (mocap / joints)
    occlusion_extra: float = 0.0  # added to occlusion_radius for this object (large objects)


def quat_yaw(q: jax.Array) -> jax.Array:
    """Yaw of a (w, x, y, z) quaternion."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def yaw_quat(yaw: jax.Array) -> jax.Array:
    return jnp.stack([jnp.cos(yaw / 2), jnp.zeros_like(yaw), jnp.zeros_like(yaw), jnp.sin(yaw / 2)], -1)


class GantryEnv(Env):
    """Base class of the tasks: a gantry arm with a parallel gripper and a few task objects.

    Subclasses set `name`, `xml`, `objects`, `kf_times`, `default_episode_length` and implement
    `_sample_instance`, `_keyframes`, `_success` (and optionally `_update_task_info`).
    """

    name: ClassVar[str] = ""
    xml: ClassVar[str] = ""
    objects: ClassVar[Sequence[ObjectSpec]] = ()
    kf_times: ClassVar[Sequence[int]] = ()
    # the two precision-critical stages as (first, last) keyframe indices into kf_times (ENVS.md)
    critical_keyframes: ClassVar[tuple[tuple[int, int], ...]] = ((2, 3), (6, 7))
    default_episode_length: ClassVar[int]  # the step limit `make` puts into the config
    main_object: ClassVar[str] = ""  # body kicked by the mid-episode disturbance ("" = none)
    home: ClassVar[tuple] = (0.0, 0.0, 0.18)

    @classmethod
    def critical_stages(cls) -> tuple[tuple[int, int], ...]:
        """The precision-critical stages as (first, last) control steps, the same in every
        instance (e.g. place_pad: grasp 60-72, release 165-177; docs/ENVS.md's table)."""
        return tuple((int(cls.kf_times[a]), int(cls.kf_times[b])) for a, b in cls.critical_keyframes)

    def __init__(self, config: EnvConfig, task_id: int = 0):
        self.config = config
        self.task_id = task_id
        spec = mujoco.MjSpec.from_file(os.path.join(ASSETS, self.xml))
        self.distractor_names = ("distractor0", "distractor1") if config.distractors else ()
        if not config.distractors:
            for name in ("distractor0", "distractor1"):
                spec.delete(spec.body(name))
        mj = spec.compile()
        mj.opt.timestep = config.ctrl_dt / config.n_substeps
        self.mj_model = mj
        self._mjx_model = mjx.put_model(mj, impl="jax")
        self._data0 = mjx.make_data(mj, impl="jax")

        def qposadr(joint) -> int:
            return int(mj.joint(joint).qposadr[0])

        def free_joint(body: str):
            return mj.joint(int(mj.body(body).jntadr[0]))

        self._robot_qadr = np.array([qposadr(n) for n in ("x", "y", "z", "yaw")], np.int32)
        self._finger_qadr = np.array([qposadr(n) for n in ("finger_left", "finger_right")], np.int32)
        self._tcp_site = mj.site("tcp").id
        tokens = list(self.objects) + [
            ObjectSpec(n, "distractor", (0.015, 0.015, 0.015), True) for n in self.distractor_names
        ]
        assert len(tokens) <= MAX_OBJECTS
        self._tokens = tokens
        self._token_body = np.array([mj.body(o.body).id for o in tokens], np.int32)
        self._free_qadr = {o.body: int(free_joint(o.body).qposadr[0]) for o in tokens if o.free}
        self._free_dadr = {o.body: int(free_joint(o.body).dofadr[0]) for o in tokens if o.free}
        self._body_id = {o.body: mj.body(o.body).id for o in tokens}
        # static fixtures are mocap bodies (placed through data.mocap_pos); bodies with their own
        # joints (the buttons) are placed by the task through qpos
        self._mocap_id = {o.body: int(mj.body(o.body).mocapid[0]) for o in tokens if not o.free}
        self._mocap_id = {k: v for k, v in self._mocap_id.items() if v >= 0}
        sizes = np.zeros((MAX_OBJECTS, 3), np.float32)
        types = np.zeros((MAX_OBJECTS,), np.int32)
        for i, o in enumerate(tokens):
            sizes[i] = o.size
            types[i] = OBJECT_TYPES[o.kind]
        self._sizes, self._types = sizes, types
        self._mask = np.arange(MAX_OBJECTS) < len(tokens)
        self._occ_extra = np.array([o.occlusion_extra for o in tokens], np.float32)
        # bodies and geoms whose mass / friction the randomized setting scales
        free_bodies = [mj.body(o.body).id for o in tokens if o.free]
        self._rand_bodies = np.array(free_bodies, np.int32)
        self._rand_geoms = np.array([g for g in range(mj.ngeom) if mj.geom_bodyid[g] in free_bodies], np.int32)
        self._kf_times = np.asarray(self.kf_times, np.int32)
        self._act_low, self._act_high = jnp.asarray(ACTION_LOW), jnp.asarray(ACTION_HIGH)
        self._setup()

    # ----------------------------------------------------------------- subclass hooks
    def _setup(self) -> None:
        """Task-specific ids (called at the end of __init__)."""

    def _sample_instance(self, key: jax.Array) -> dict:
        """Returns {"free": {body: (x, y, z, yaw)}, "static": {mocap body: (x, y, yaw)},
        optionally "qpos": {qpos address: value}}."""
        raise NotImplementedError

    def _keyframes(self, step, proprio, objects, mode) -> jax.Array:
        """(n_kf, 5) keyframes at `kf_times` from an observation (noisy or true)."""
        raise NotImplementedError

    def _success(self, data: mjx.Data, info: dict) -> jax.Array:
        raise NotImplementedError

    def _init_task_info(self, data: mjx.Data) -> dict:
        return {}

    def _update_task_info(self, data: mjx.Data, info: dict) -> dict:
        return {}

    # ----------------------------------------------------------------- properties
    @property
    def action_size(self) -> int:
        return ACTION_DIM

    @property
    def mjx_model(self) -> mjx.Model:
        return self._mjx_model

    @property
    def randomizes_physics(self) -> bool:
        return tuple(self.config.mass_scale) != (1.0, 1.0) or tuple(self.config.friction_scale) != (1.0, 1.0)

    # ----------------------------------------------------------------- helpers
    def _model(self, info: dict) -> mjx.Model:
        """The model of this env: per-env mass / friction when the setting randomises them."""
        if not self.randomizes_physics:
            return self._mjx_model
        return self._mjx_model.replace(
            body_mass=info["body_mass"], body_inertia=info["body_inertia"], geom_friction=info["geom_friction"]
        )

    def tcp(self, data: mjx.Data) -> jax.Array:
        return data.site_xpos[self._tcp_site]

    def _object_poses(self, data: mjx.Data):
        pos = data.xpos[self._token_body]
        yaw = quat_yaw(data.xquat[self._token_body])
        return pos, yaw

    def _get_obs(self, data: mjx.Data, info: dict, key: jax.Array | None) -> dict:
        """The observation; with `key` the object tokens get the noise model of `EnvConfig`."""
        cfg = self.config
        tcp = self.tcp(data)
        yaw = data.qpos[self._robot_qadr[3]]
        finger = jnp.mean(data.qpos[self._finger_qadr]) / FINGER_TRAVEL
        t = info["step"].astype(jnp.float32) / cfg.episode_length
        proprio = jnp.concatenate(
            [tcp, jnp.stack([jnp.sin(yaw), jnp.cos(yaw), finger]), info["last_action"], t[None]]
        )
        pos, oyaw = self._object_poses(data)
        if key is not None:
            d = jnp.linalg.norm(pos - tcp, axis=-1)
            occ = (d < cfg.occlusion_radius + self._occ_extra).astype(jnp.float32)
            s_pos = cfg.obs_pos_sigma0 + cfg.obs_pos_slope * d + cfg.occlusion_pos_sigma * occ
            s_yaw = cfg.obs_yaw_sigma0 + cfg.obs_yaw_slope * d + cfg.occlusion_yaw_sigma * occ
            k1, k2 = jax.random.split(key)
            scale = jnp.array([1.0, 1.0, cfg.obs_z_scale])
            pos = pos + jax.random.normal(k1, pos.shape) * s_pos[:, None] * scale
            oyaw = oyaw + jax.random.normal(k2, oyaw.shape) * s_yaw
        n = len(self._tokens)
        tok = jnp.concatenate([pos, jnp.sin(oyaw)[:, None], jnp.cos(oyaw)[:, None], self._sizes[:n]], -1)
        tok = jnp.zeros((MAX_OBJECTS, OBJECT_DIM)).at[:n].set(tok)
        tok = jnp.where(self._mask[:, None], tok, 0.0)
        return {
            "proprio": proprio.astype(jnp.float32),
            "objects": tok.astype(jnp.float32),
            "object_type": jnp.asarray(self._types),
            "object_mask": jnp.asarray(self._mask),
            "task_id": jnp.asarray(self.task_id, jnp.int32),
        }

    def true_obs(self, state: State) -> dict:
        """The observation without noise (what the closed-loop expert reads)."""
        return self._get_obs(state.data, state.info, None)

    # ----------------------------------------------------------------- API
    def reset(self, key: jax.Array) -> State:
        cfg = self.config
        m = self._mjx_model
        k_inst, k_mode, k_home, k_mass, k_fric, k_dist, k_db, k_obs, k_rng, k_bias = jax.random.split(key, 10)
        inst = self._sample_instance(k_inst)
        mode = jax.random.bernoulli(k_mode).astype(jnp.int32)

        mocap_pos, mocap_quat = self._data0.mocap_pos, self._data0.mocap_quat
        for name, (x, y, yaw) in inst["static"].items():
            i = self._mocap_id[name]
            mocap_pos = mocap_pos.at[i, 0:2].set(jnp.stack([x, y]))
            mocap_quat = mocap_quat.at[i].set(yaw_quat(yaw))

        qpos = self._data0.qpos
        home = jnp.asarray(self.home) + cfg.home_jitter * jax.random.uniform(k_home, (3,), minval=-1, maxval=1)
        qpos = qpos.at[self._robot_qadr[:3]].set(home)
        free = dict(inst["free"])
        if self.distractor_names:
            free.update(self._sample_distractors(k_dist, inst))
        for adr, value in inst.get("qpos", {}).items():
            qpos = qpos.at[adr].set(value)
        for name, (x, y, z, yaw) in free.items():
            a = self._free_qadr[name]
            qpos = qpos.at[a : a + 3].set(jnp.stack([x, y, z]))
            qpos = qpos.at[a + 3 : a + 7].set(yaw_quat(yaw))

        nb = len(self._rand_bodies)
        mass_s = jax.random.uniform(k_mass, (nb,), minval=cfg.mass_scale[0], maxval=cfg.mass_scale[1])
        fric_s = jax.random.uniform(k_fric, (), minval=cfg.friction_scale[0], maxval=cfg.friction_scale[1])
        body_mass = m.body_mass.at[self._rand_bodies].multiply(mass_s)
        body_inertia = m.body_inertia.at[self._rand_bodies].multiply(mass_s[:, None])
        geom_friction = m.geom_friction.at[self._rand_geoms, 0].multiply(fric_s)

        kd1, kd2, kd3, kd4 = jax.random.split(k_db, 4)
        disturb_on = jax.random.bernoulli(kd1, cfg.disturb_prob)
        disturb_step = jnp.where(
            disturb_on, jax.random.randint(kd2, (), cfg.disturb_start, max(cfg.disturb_end, cfg.disturb_start + 1)), -1
        )
        ang = jax.random.uniform(kd3, (), maxval=2 * jnp.pi)
        dist = jax.random.uniform(kd4, (), minval=cfg.disturb_shift[0], maxval=cfg.disturb_shift[1])
        disturb_shift = dist * jnp.stack([jnp.cos(ang), jnp.sin(ang)])

        ctrl = jnp.zeros(self.mj_model.nu).at[0:3].set(home)
        last_action = jnp.concatenate([home, jnp.zeros(2)])
        info = {
            "rng": k_rng,
            "step": jnp.asarray(0, jnp.int32),
            "mode": mode,
            "last_action": last_action,
            "action_bias": cfg.action_bias * jax.random.normal(k_bias, (3,)),
            "disturb_step": disturb_step.astype(jnp.int32),
            "disturb_shift": disturb_shift,
        }
        if self.randomizes_physics:
            info.update(body_mass=body_mass, body_inertia=body_inertia, geom_friction=geom_friction)
        data = self._data0.replace(
            qpos=qpos, qvel=jnp.zeros_like(self._data0.qvel), ctrl=ctrl, mocap_pos=mocap_pos, mocap_quat=mocap_quat
        )
        data = mjx.kinematics(self._model(info), data)
        info.update(self._init_task_info(data))
        obs = self._get_obs(data, info, k_obs)
        metrics = {"success": jnp.zeros(()), "steps": jnp.zeros(())}
        return State(data, obs, jnp.zeros(()), jnp.zeros(()), metrics, info)

    def _sample_distractors(self, key, inst) -> dict:
        """Distractor cubes on the far side of the table, away from the task's objects."""
        out = {}
        keys = jax.random.split(key, len(self.distractor_names))
        for i, (name, k) in enumerate(zip(self.distractor_names, keys)):
            ka, kb, kc = jax.random.split(k, 3)
            x = jax.random.uniform(ka, (), minval=-0.25, maxval=0.25)
            side = 1.0 if i == 0 else -1.0
            y = side * jax.random.uniform(kb, (), minval=0.2, maxval=0.3)
            out[name] = (x, y, jnp.asarray(0.015), jax.random.uniform(kc, (), maxval=jnp.pi))
        return out

    def step(self, state: State, action: jax.Array) -> State:
        cfg = self.config
        info = state.info
        rng, k_obs, k_act = jax.random.split(info["rng"], 3)
        a = jnp.clip(action.astype(jnp.float32), self._act_low, self._act_high)
        xyz = a[0:3] + info["action_bias"] + cfg.action_noise * jax.random.normal(k_act, (3,))
        f = a[4] * FINGER_TRAVEL
        ctrl = jnp.concatenate([xyz, a[3:4], jnp.stack([f, f])])
        data = state.data.replace(ctrl=ctrl)
        if self.main_object and cfg.disturb_prob > 0:
            # the knock: the object jumps by disturb_shift and is left at rest (before this step's physics)
            qa, da = self._free_qadr[self.main_object], self._free_dadr[self.main_object]
            now = info["step"] == info["disturb_step"]
            qpos = data.qpos.at[qa : qa + 2].add(jnp.where(now, 1.0, 0.0) * info["disturb_shift"])
            qvel = jnp.where(now, data.qvel.at[da : da + 6].set(0.0), data.qvel)
            data = data.replace(qpos=qpos, qvel=qvel)
        model = self._model(info)
        data = jax.lax.fori_loop(0, cfg.n_substeps, lambda _, d: mjx.step(model, d), data)
        step = info["step"] + 1
        info = {**info, "rng": rng, "step": step, "last_action": a}
        info = {**info, **self._update_task_info(data, info)}
        success = jnp.maximum(state.metrics["success"], self._success(data, info).astype(jnp.float32))
        done = jnp.maximum(success, (step >= cfg.episode_length).astype(jnp.float32))
        obs = self._get_obs(data, info, k_obs)
        metrics = {"success": success, "steps": step.astype(jnp.float32)}
        new = State(data, obs, success, done, metrics, info)
        # after done the state is frozen: chunk executors can mask by simply stepping on
        return jax.tree.map(lambda old, nw: jnp.where(state.done > 0, old, nw), state, new)

    # ----------------------------------------------------------------- experts (envs_mjx/expert.py)
    def expert_chunk(self, obs: dict, step: jax.Array, key: jax.Array, horizon: int, mode=None) -> jax.Array:
        """`expert.expert_chunk`: `horizon` targets from an observation; `mode=None` draws one."""
        return expert.expert_chunk(self, obs, step, key, horizon, mode)

    def expert_chunk_from_state(self, state: State, key: jax.Array, horizon: int, noisy: bool = True) -> jax.Array:
        """`expert.expert_chunk_from_state`: from the state's (noisy) observation and mode."""
        return expert.expert_chunk_from_state(self, state, key, horizon, noisy)

    def expert_action(self, state: State) -> jax.Array:
        """`expert.expert_action`: the closed-loop expert's action from the true state."""
        return expert.expert_action(self, state)
