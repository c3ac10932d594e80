"""Replay recorded episodes with MuJoCo's own offscreen renderer.

An episode is recorded on the device as positions per control step (`record_schedule`, one flat
scan over control steps for cheap planners such as the scripted expert, or any batched rollout
that keeps `qpos`, `mocap_pos`, `mocap_quat` per step: `EpisodeTrace.from_chunks` takes a decision
scan's (D, H) layout), pulled to the host once, held in an `EpisodeTrace`, and rendered on the
host: set the positions into an `MjData`, `mj_forward`, `mujoco.Renderer.render`.

    backend = select_gl_backend()                        # before the first Renderer
    rec = jax.jit(lambda s, k: record_schedule(env.step, plan, hfn, s, k, 50, env.episode_length))(s0, k)
    trace = EpisodeTrace.from_padded("hang_ring", "fixed-50", **jax.device_get(rec.as_dict()))
    frames = render_trace(env.mj_model, trace)           # (T+1, 120, 160, 3) uint8

Headless OpenGL: mujoco reads `MUJOCO_GL` when it is imported (`mujoco.rendering.classic.
gl_context`); `select_gl_backend` probes backends in subprocesses and switches this process to the
first that works. EGL needs a GPU driver's libEGL, OSMesa needs Debian's `libosmesa6`.
This module imports mujoco, jax, flax and numpy only (never bcp_jax).
"""

from __future__ import annotations

import copy
import dataclasses
import importlib
import os
import subprocess
import sys
from typing import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

# ----------------------------------------------------------------------------- trace


@dataclasses.dataclass(frozen=True)
class EpisodeTrace:
    """One episode of T executed control steps, on the host (numpy).

    Index 0 of the position arrays is the state after reset, index t + 1 the state after step t.
    `replan[t]`: a new chunk started at step t (one base-policy call), planned from state t.
    `horizon[t]`: the chosen horizon of the chunk being executed at step t; `chunk_index[t]`: its
    0-based decision index.
    """

    task: str
    strategy: str
    qpos: np.ndarray  # (T+1, nq) float
    mocap_pos: np.ndarray  # (T+1, nmocap, 3) float
    mocap_quat: np.ndarray  # (T+1, nmocap, 4) float
    replan: np.ndarray  # (T,) bool
    horizon: np.ndarray  # (T,) int32
    chunk_index: np.ndarray  # (T,) int32
    success: bool

    def __post_init__(self):
        T = len(self.replan)
        want = {
            "qpos": (T + 1, None),
            "mocap_pos": (T + 1, None, 3),
            "mocap_quat": (T + 1, None, 4),
            "horizon": (T,),
            "chunk_index": (T,),
        }
        for name, shape in want.items():
            got = np.shape(getattr(self, name))
            if len(got) != len(shape) or any(w is not None and w != g for w, g in zip(shape, got)):
                raise ValueError(f"EpisodeTrace.{name} has shape {got}, want {shape} (T={T} from replan)")

    @property
    def num_steps(self) -> int:
        return len(self.replan)

    @property
    def replan_steps(self) -> np.ndarray:
        """Control steps at which a chunk started."""
        return np.flatnonzero(self.replan)

    @classmethod
    def from_padded(
        cls,
        task: str,
        strategy: str,
        *,
        qpos,
        mocap_pos,
        mocap_quat,
        replan,
        horizon,
        chunk_index,
        success,
        executed_steps,
    ) -> "EpisodeTrace":
        """A trace from one episode's fixed-length arrays (a scan of `num_steps` steps that keeps
        stepping a frozen state after done): keeps the first `executed_steps` steps."""
        T = int(executed_steps)
        return cls(
            task=task,
            strategy=strategy,
            qpos=np.asarray(qpos)[: T + 1],
            mocap_pos=np.asarray(mocap_pos)[: T + 1],
            mocap_quat=np.asarray(mocap_quat)[: T + 1],
            replan=np.asarray(replan, bool)[:T],
            horizon=np.asarray(horizon, np.int32)[:T],
            chunk_index=np.asarray(chunk_index, np.int32)[:T],
            success=bool(np.asarray(success) > 0),
        )

    @classmethod
    def from_chunks(
        cls,
        task: str,
        strategy: str,
        *,
        qpos0,
        mocap_pos0,
        mocap_quat0,
        qpos,
        mocap_pos,
        mocap_quat,
        executed,
        horizon,
        success,
    ) -> "EpisodeTrace":
        """A trace from one episode of a decision scan (outer scan over D decisions, inner over
        the H actions of each chunk, as `bcp_jax.rollout.chunked_rollout`).

        Args:
          qpos0, mocap_pos0, mocap_quat0: positions after reset, (nq,), (nmocap, 3), (nmocap, 4).
          qpos, mocap_pos, mocap_quat: (D, H, ...) positions after each inner step.
          executed: (D, H) bool, the inner steps really applied (inside the horizon, before done).
          horizon: (D,) the chosen horizon of each decision.
          success: episode success.
        """
        ex = np.asarray(executed, bool)
        D, H = ex.shape
        flat = ex.reshape(-1)
        decision = np.repeat(np.arange(D, dtype=np.int32), H)[flat]
        first = np.concatenate([[True], decision[1:] != decision[:-1]]) if len(decision) else np.zeros(0, bool)
        pick = lambda x0, xs: np.concatenate([np.asarray(x0)[None], np.asarray(xs).reshape(D * H, *np.shape(x0))[flat]])
        return cls(
            task=task,
            strategy=strategy,
            qpos=pick(qpos0, qpos),
            mocap_pos=pick(mocap_pos0, mocap_pos),
            mocap_quat=pick(mocap_quat0, mocap_quat),
            replan=first,
            horizon=np.asarray(horizon, np.int32)[decision],
            chunk_index=decision,
            success=bool(np.asarray(success) > 0),
        )


# ----------------------------------------------------------------------------- recording


@struct.dataclass
class ScheduleRecord:
    """`record_schedule` output for one episode of `num_steps` scanned steps (see EpisodeTrace)."""

    success: jax.Array  # () float32
    executed_steps: jax.Array  # () int32
    qpos: jax.Array  # (num_steps + 1, nq)
    mocap_pos: jax.Array  # (num_steps + 1, nmocap, 3)
    mocap_quat: jax.Array  # (num_steps + 1, nmocap, 4)
    replan: jax.Array  # (num_steps,) bool, False once done
    horizon: jax.Array  # (num_steps,) int32
    chunk_index: jax.Array  # (num_steps,) int32

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


def record_schedule(
    step_fn: Callable,
    plan_fn: Callable,
    horizon_fn: Callable,
    state,
    key: jax.Array,
    chunk_size: int,
    num_steps: int,
) -> ScheduleRecord:
    """Runs one episode of chunked execution as a flat scan over control steps and records the
    positions after every step and the replan flags. Unbatched: `jax.vmap` it.

    Semantics of the project's chunk executor: at a replan the planner's chunk of `chunk_size`
    actions is taken and its first `horizon_fn(decision_index, key)` (clipped to 1..chunk_size)
    are executed, then the next replan; once `state.done` the (frozen) state is stepped on and
    nothing counts. The planner is evaluated at every step but its chunk only taken at a replan
    (the former `envs_mjx.chunking.execute_schedule`), so this suits cheap planners (scripted
    experts): `num_steps` env steps whatever the horizons. Decision d plans with
    `split(fold_in(key, d))[0]` and draws its horizon with `[1]`.

    Args:
      step_fn: env step `(state, action) -> state`, freezing the state once done.
      plan_fn: `(state, key) -> (chunk_size, d_a)`.
      horizon_fn: `(decision_index, key) -> int`.
      state: the state after reset.
      key: PRNG key of planning and horizons.
      chunk_size: H, static.
      num_steps: scanned steps, static (the env's episode_length reaches the step limit).
    """

    def body(carry, _):
        state, chunk, pos, horizon, dec, steps = carry
        running = state.done <= 0
        need = (pos >= horizon) & running
        k_plan, k_h = jax.random.split(jax.random.fold_in(key, dec))
        chunk = jnp.where(need, plan_fn(state, k_plan), chunk)
        horizon = jnp.where(need, jnp.clip(horizon_fn(dec, k_h), 1, chunk_size), horizon)
        pos = jnp.where(need, 0, pos)
        dec = dec + need.astype(jnp.int32)
        state = step_fn(state, chunk[jnp.minimum(pos, chunk_size - 1)])
        steps = steps + running.astype(jnp.int32)
        d = state.data
        out = (d.qpos, d.mocap_pos, d.mocap_quat, need, horizon.astype(jnp.int32), dec - 1)
        return (state, chunk, pos + 1, horizon, dec, steps), out

    zero = jnp.zeros((), jnp.int32)
    d_a = jax.eval_shape(plan_fn, state, key).shape[-1]
    init = (state, jnp.zeros((chunk_size, d_a)), zero, zero, zero, zero)
    (final, _, _, _, _, steps), (qpos, mpos, mquat, replan, horizon, chunk_index) = jax.lax.scan(
        body, init, None, length=num_steps
    )
    first = lambda x0, xs: jnp.concatenate([x0[None], xs])
    d0 = state.data
    return ScheduleRecord(
        success=final.metrics["success"],
        executed_steps=steps,
        qpos=first(d0.qpos, qpos),
        mocap_pos=first(d0.mocap_pos, mpos),
        mocap_quat=first(d0.mocap_quat, mquat),
        replan=replan,
        horizon=horizon,
        chunk_index=chunk_index,
    )


# ----------------------------------------------------------------------------- GL backend

_PROBE = (
    "import mujoco\n"
    "m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><light pos=\"0 0 1\"/>"
    "<geom type=\"box\" size=\".1 .1 .1\"/></worldbody></mujoco>')\n"
    "d = mujoco.MjData(m); mujoco.mj_forward(m, d)\n"
    "r = mujoco.Renderer(m, 16, 16); r.update_scene(d); im = r.render(); r.close()\n"
    "assert im.shape == (16, 16, 3) and im.std() > 0, 'blank probe image'\n"
)

INSTALL_HINT = (
    "mujoco.Renderer needs a headless OpenGL backend. On a CPU-only Debian/Ubuntu machine: "
    "`apt-get install -y libosmesa6` and `export MUJOCO_GL=osmesa`; on an NVIDIA GPU machine: the "
    "driver's EGL library (`apt-get install -y libegl1`, plus libnvidia-gl for your driver) and "
    "`export MUJOCO_GL=egl`."
)

_selected: str | None = None


def _probe(backend: str, timeout: float) -> str:
    """'' when `backend` renders a probe image in a fresh interpreter, else the reason it failed."""
    env = dict(os.environ, MUJOCO_GL=backend)
    env.pop("PYOPENGL_PLATFORM", None)
    if backend in ("egl", "osmesa"):
        env["PYOPENGL_PLATFORM"] = backend
    try:
        # close_fds=False lets subprocess use posix_spawn (no fork of a multithreaded JAX process)
        p = subprocess.run(
            [sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=timeout, close_fds=False
        )
    except subprocess.TimeoutExpired:
        return f"timed out after {timeout:.0f} s"
    if p.returncode == 0:
        return ""
    lines = [ln for ln in (p.stderr or p.stdout).strip().splitlines() if ln.strip()]
    return lines[-1] if lines else f"exit status {p.returncode}"


def _activate(backend: str) -> None:
    """Makes `mujoco.Renderer` in this process use `backend` (mujoco read MUJOCO_GL at import)."""
    from mujoco.rendering.classic import gl_context

    if backend in ("egl", "osmesa"):
        platform = os.environ.get("PYOPENGL_PLATFORM", "")
        if "OpenGL" in sys.modules and platform.lower() not in ("", backend):
            raise RuntimeError(
                f"PyOpenGL was already imported with PYOPENGL_PLATFORM={platform!r}, so this process cannot "
                f"switch to MUJOCO_GL={backend}; set MUJOCO_GL={backend} before starting Python."
            )
        os.environ["PYOPENGL_PLATFORM"] = backend
    os.environ["MUJOCO_GL"] = backend
    if getattr(gl_context, "_MUJOCO_GL", None) != backend:
        importlib.reload(gl_context)  # mujoco.Renderer looks up gl_context.GLContext when constructed


def select_gl_backend(candidates: tuple[str, ...] | None = None, timeout: float = 60.0) -> str:
    """Picks a headless OpenGL backend for `mujoco.Renderer`, activates it here and returns it.

    Tries `$MUJOCO_GL` (if set), then `egl`, then `osmesa`, each in a subprocess first (a broken
    GL library can hang or crash the interpreter), and switches this process to the first that
    renders. Raises RuntimeError saying what to install when none works. Cached per process.
    """
    global _selected
    if _selected is not None and candidates is None:
        return _selected
    if candidates is None:
        env_gl = os.environ.get("MUJOCO_GL", "").strip().lower()
        candidates = tuple(dict.fromkeys([b for b in (env_gl, "egl", "osmesa") if b]))
    failures = []
    for backend in candidates:
        why = _probe(backend, timeout)
        if not why:
            _activate(backend)
            _selected = backend
            return backend
        failures.append(f"MUJOCO_GL={backend}: {why}")
    raise RuntimeError("no OpenGL backend works for offscreen rendering (" + "; ".join(failures) + "). " + INSTALL_HINT)


# ----------------------------------------------------------------------------- rendering


@dataclasses.dataclass(frozen=True)
class CameraSpec:
    """A free camera (MuJoCo `mjvCamera` fields; the task XMLs define none). The default looks at
    the workspace from the front (the -y side), 50 degrees down, x to the right: the clean
    setting's objects (|x| <= 16 cm, |y| <= 10 cm) and the hand up to about 20 cm are in view."""

    lookat: tuple = (0.0, 0.03, 0.05)
    distance: float = 0.5
    azimuth: float = 90.0
    elevation: float = -50.0

    def make(self) -> mujoco.MjvCamera:
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = self.lookat
        cam.distance, cam.azimuth, cam.elevation = self.distance, self.azimuth, self.elevation
        return cam


def frame_states(num_steps: int, frame_step: int = 1) -> list[int]:
    """States shown by the frames of a `num_steps`-step episode: every `frame_step`-th and the last."""
    idx = list(range(0, num_steps + 1, frame_step))
    return idx if idx[-1] == num_steps else idx + [num_steps]


class EpisodeRenderer:
    """Renders `EpisodeTrace`s of one model. `select_gl_backend()` runs on construction.

    Shows geom groups 0-3 (the finger pads and the pusher are in group 3) and hides sites.
    """

    def __init__(self, mj_model: mujoco.MjModel, width: int = 160, height: int = 120, camera: CameraSpec | None = None):
        select_gl_backend()
        gl = mj_model.vis.global_
        if width > gl.offwidth or height > gl.offheight:
            mj_model = copy.copy(mj_model)  # a bigger offscreen buffer without touching the env's model
            mj_model.vis.global_.offwidth = max(width, gl.offwidth)
            mj_model.vis.global_.offheight = max(height, gl.offheight)
        self.model = mj_model
        self.data = mujoco.MjData(mj_model)
        self.camera = (camera or CameraSpec()).make()
        self.option = mujoco.MjvOption()
        self.option.geomgroup[:4] = 1
        self.option.sitegroup[:] = 0
        self._renderer = mujoco.Renderer(mj_model, height, width)

    def render_state(self, qpos, mocap_pos=None, mocap_quat=None) -> np.ndarray:
        """(height, width, 3) uint8 image of one set of positions."""
        d = self.data
        d.qpos[:] = qpos
        if self.model.nmocap:
            d.mocap_pos[:] = mocap_pos
            d.mocap_quat[:] = mocap_quat
        mujoco.mj_forward(self.model, d)
        self._renderer.update_scene(d, self.camera, self.option)
        return self._renderer.render().copy()

    def render(self, trace: EpisodeTrace, frame_step: int = 1) -> np.ndarray:
        """(n_frames, height, width, 3) uint8: states 0, frame_step, 2 frame_step, ... and always the
        last state T (frame j = state min(j * frame_step, T))."""
        if trace.qpos.shape[1] != self.model.nq:
            raise ValueError(f"trace has nq={trace.qpos.shape[1]}, the model {self.model.nq} (same task and setting?)")
        idx = frame_states(trace.num_steps, frame_step)
        return np.stack([self.render_state(trace.qpos[i], trace.mocap_pos[i], trace.mocap_quat[i]) for i in idx])

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def render_trace(
    mj_model: mujoco.MjModel,
    trace: EpisodeTrace,
    width: int = 160,
    height: int = 120,
    camera: CameraSpec | None = None,
    frame_step: int = 1,
) -> np.ndarray:
    """(len(frame_states(T, frame_step)), height, width, 3) uint8 frames of `trace`."""
    with EpisodeRenderer(mj_model, width, height, camera) as r:
        return r.render(trace, frame_step)
