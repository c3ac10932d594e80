"""The six tasks. Each has two precision-critical stages at fixed times (see docs/ENVS.md).

Keyframe times (`kf_times`) are the same for every instance of a task, so the grasp and the
placement happen at the same control steps in every episode; only the positions come from the
(noisy) observation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs_mjx.expert import kf, nearest_equivalent, obj_xy, obj_yaw, rot2, square_yaw, wrap_angle
from envs_mjx.gantry import GantryEnv, ObjectSpec, quat_yaw

ABOVE_Z = 0.10  # pre-grasp / pre-place height of the tcp
CARRY_Z = 0.12
OPEN_Q = 0.008  # finger slide below this counts as released (opening > 80 %)


def _uniform(key, lo, hi, shape=()):
    return jax.random.uniform(key, shape, minval=lo, maxval=hi)


class PickPlaceEnv(GantryEnv):
    """Pick object 0 and put it at object 1. Subclasses set heights and the success test.

    Keyframes (index: time): 0 home, 1 above the object (offset by the mode's approach side),
    2 at the grasp, 3 closed (critical: grasp), 4 lifted, 5 above the goal, 6 at the goal,
    7 open (critical: placement), 8 retreat.
    """

    grasp_z = 0.026
    place_z = 0.028
    above_z = ABOVE_Z
    carry_z = CARRY_Z
    retreat_z = CARRY_Z
    approach = 0.03  # approach side offset (m) of keyframe 1, sign from the mode
    symmetric_grasp = True  # grasp yaw folded to the object's square symmetry
    rotate_to_goal = False  # align the gripper yaw with the goal's yaw (period pi/2)

    def _sample_instance(self, key):
        cfg = self.config
        k = jax.random.split(key, 7)
        sign = jnp.where(jax.random.bernoulli(k[0]), 1.0, -1.0)
        ox = sign * _uniform(k[1], cfg.x_near, cfg.x_far)
        oy = _uniform(k[2], -cfg.y_range, cfg.y_range)
        gx = -sign * _uniform(k[3], cfg.x_near, cfg.x_far)
        gy = _uniform(k[4], -cfg.y_range, cfg.y_range)
        oyaw = _uniform(k[5], -cfg.yaw_range, cfg.yaw_range)
        gyaw = _uniform(k[6], -cfg.yaw_range, cfg.yaw_range) * self.goal_yaw_scale
        return self._instance(ox, oy, oyaw, gx, gy, gyaw)

    goal_yaw_scale = 1.0

    def _grasp_point(self, objects, mode):
        """(xy, yaw) of the gripper at the grasp, from object 0's estimate."""
        yaw = obj_yaw(objects, 0)
        base = square_yaw(yaw) if self.symmetric_grasp else yaw
        return obj_xy(objects, 0), wrap_angle(base + mode * (jnp.pi / 2))

    def _place_point(self, objects, tcp_yaw, mode):
        """(xy, yaw) of the gripper at the placement, from object 1's estimate."""
        yaw = tcp_yaw
        if self.rotate_to_goal:
            yaw = nearest_equivalent(obj_yaw(objects, 1), tcp_yaw, jnp.pi / 2)
        return obj_xy(objects, 1), yaw

    def _keyframes(self, step, proprio, objects, mode):
        t = self._kf_times
        tcp_xy = proprio[0:2]
        tcp_yaw = jnp.arctan2(proprio[3], proprio[4])
        holding = step >= t[3]  # after the close keyframe the object is in the hand
        g_xy, g_yaw = self._grasp_point(objects, mode)
        g_xy = jnp.where(holding, tcp_xy, g_xy)
        g_yaw = jnp.where(holding, tcp_yaw, g_yaw)
        p_xy, p_yaw = self._place_point(objects, g_yaw, mode)
        side = jnp.where(mode > 0, 1.0, -1.0)
        app = jnp.array([0.0, self.approach]) * side
        home = jnp.asarray(self.home, jnp.float32)
        return jnp.stack(
            [
                kf(home[0:2], home[2], 0.0, 0.0),
                kf(g_xy + app, self.above_z, g_yaw, 0.0),
                kf(g_xy, self.grasp_z, g_yaw, 0.0),
                kf(g_xy, self.grasp_z, g_yaw, 1.0),
                kf(g_xy, self.carry_z, g_yaw, 1.0),
                kf(p_xy, self.carry_z, p_yaw, 1.0),
                kf(p_xy, self.place_z, p_yaw, 1.0),
                kf(p_xy, self.place_z, p_yaw, 0.0),
                kf(p_xy, self.retreat_z, p_yaw, 0.0),
            ]
        )

    def _fingers_open(self, data):
        return jnp.mean(data.qpos[self._finger_qadr]) < OPEN_Q

    def _pos(self, data, body):
        return data.xpos[self._body_id[body]]


class PlacePad(PickPlaceEnv):
    """Pick a 4 cm cube, set it down on a 5 cm pad: cube centre within 1.5 cm of the pad's."""

    name = "place_pad"
    xml = "place_pad.xml"
    objects = (ObjectSpec("cube", "cube", (0.02, 0.02, 0.02), True), ObjectSpec("pad", "pad", (0.025, 0.025, 0.001), False))
    kf_times = (0, 35, 60, 72, 95, 140, 165, 177, 200)
    default_episode_length = 250
    main_object = "cube"
    place_z = 0.028
    tolerance = 0.015

    def _instance(self, ox, oy, oyaw, gx, gy, gyaw):
        return {"free": {"cube": (ox, oy, jnp.asarray(0.02), oyaw)}, "static": {"pad": (gx, gy, gyaw)}}

    def _success(self, data, info):
        c, p = self._pos(data, "cube"), self._pos(data, "pad")
        on = (jnp.linalg.norm(c[0:2] - p[0:2]) < self.tolerance) & (c[2] < 0.025)
        return on & self._fingers_open(data) & (self.tcp(data)[2] > 0.07)


class StackBlocks(PickPlaceEnv):
    """Stack a 4 cm cube on a heavier 4 cm base cube: centres within 1.5 cm, base on the table."""

    name = "stack_blocks"
    xml = "stack_blocks.xml"
    objects = (
        ObjectSpec("cube", "cube", (0.02, 0.02, 0.02), True),
        ObjectSpec("base", "base_cube", (0.02, 0.02, 0.02), True),
    )
    kf_times = (0, 40, 65, 77, 100, 150, 178, 190, 215)
    default_episode_length = 265
    main_object = "cube"
    place_z = 0.068
    retreat_z = 0.14
    tolerance = 0.015

    def _instance(self, ox, oy, oyaw, gx, gy, gyaw):
        return {
            "free": {"cube": (ox, oy, jnp.asarray(0.02), oyaw), "base": (gx, gy, jnp.asarray(0.02), gyaw)},
            "static": {},
        }

    def _success(self, data, info):
        c, b = self._pos(data, "cube"), self._pos(data, "base")
        on = (jnp.linalg.norm(c[0:2] - b[0:2]) < self.tolerance) & (jnp.abs(c[2] - b[2] - 0.04) < 0.006)
        return on & (b[2] < 0.025) & self._fingers_open(data) & (self.tcp(data)[2] > 0.11)


class PegInsert(PickPlaceEnv):
    """Insert a 2.4 cm square peg into a 4.0 cm socket (8 mm clearance a side), then let go."""

    name = "peg_insert"
    xml = "peg_insert.xml"
    objects = (ObjectSpec("peg", "peg", (0.012, 0.012, 0.04), True), ObjectSpec("socket", "socket", (0.04, 0.04, 0.015), False))
    kf_times = (0, 35, 60, 72, 100, 145, 175, 187, 210)
    critical_keyframes = ((2, 3), (5, 7))  # the insertion runs from above the socket to the release
    default_episode_length = 260
    main_object = "peg"
    above_z = 0.13  # finger tips clear the 8 cm peg while the hand comes in from the side
    grasp_z = 0.058
    carry_z = 0.15
    place_z = 0.062
    retreat_z = 0.15
    rotate_to_goal = True
    goal_yaw_scale = 0.5

    def _instance(self, ox, oy, oyaw, gx, gy, gyaw):
        return {"free": {"peg": (ox, oy, jnp.asarray(0.04), oyaw)}, "static": {"socket": (gx, gy, gyaw)}}

    def _success(self, data, info):
        c, s = self._pos(data, "peg"), self._pos(data, "socket")
        inserted = (jnp.linalg.norm(c[0:2] - s[0:2]) < 0.012) & (c[2] < 0.052)
        return inserted & self._fingers_open(data) & (self.tcp(data)[2] > 0.1)


class PutInBasket(PickPlaceEnv):
    """Pick a 4 cm ball and drop it into a basket with a 6.4 cm opening and 4 cm walls."""

    name = "put_in_basket"
    xml = "put_in_basket.xml"
    objects = (ObjectSpec("ball", "ball", (0.02, 0.02, 0.02), True), ObjectSpec("basket", "basket", (0.042, 0.042, 0.02), False))
    kf_times = (0, 30, 55, 67, 90, 130, 150, 162, 185)
    default_episode_length = 235
    main_object = "ball"
    symmetric_grasp = False
    place_z = 0.075
    goal_yaw_scale = 0.0

    def _grasp_point(self, objects, mode):
        return obj_xy(objects, 0), mode * (jnp.pi / 2)

    def _instance(self, ox, oy, oyaw, gx, gy, gyaw):
        return {"free": {"ball": (ox, oy, jnp.asarray(0.02), oyaw)}, "static": {"basket": (gx, gy, gyaw)}}

    def _success(self, data, info):
        c, b = self._pos(data, "ball"), self._pos(data, "basket")
        inside = jnp.all(jnp.abs(c[0:2] - b[0:2]) < 0.032) & (c[2] < 0.03)
        return inside & self._fingers_open(data)


class HangRing(PickPlaceEnv):
    """Pick a square ring by one side (the mode picks which) and hang it over a vertical post."""

    name = "hang_ring"
    xml = "hang_ring.xml"
    # the ring is 8 cm wide and, held by one side, covers the post while it is lowered: both
    # tokens are occluded out to occlusion_radius + 4 cm / 3.4 cm from the tcp
    objects = (
        ObjectSpec("ring", "ring", (0.04, 0.04, 0.006), True, occlusion_extra=0.04),
        ObjectSpec("post", "post", (0.008, 0.008, 0.045), False, occlusion_extra=0.034),
    )
    kf_times = (0, 40, 65, 77, 105, 155, 185, 197, 220)
    critical_keyframes = ((2, 3), (5, 7))  # lowering the ring over the post until it is let go
    default_episode_length = 270
    main_object = "ring"
    # 6 mm below the other tasks' grasp height: with the randomized setting's z calibration bias
    # (up to about +8 mm) the 5 cm finger pads still cover most of the 12 mm ring side
    grasp_z = 0.020
    carry_z = 0.16
    place_z = 0.05
    retreat_z = 0.14
    half_side = 0.034
    goal_yaw_scale = 0.0

    def _side(self, mode):
        return jnp.where(mode > 0, 1.0, -1.0) * self.half_side

    def _grasp_point(self, objects, mode):
        ryaw = obj_yaw(objects, 0)
        xy = obj_xy(objects, 0) + rot2(ryaw, jnp.stack([self._side(mode), 0.0]))
        return xy, wrap_angle(ryaw + jnp.pi / 2)

    def _place_point(self, objects, tcp_yaw, mode):
        # the ring's centre sits at -side along the ring's x axis (= tcp yaw - pi/2) from the tcp
        off = rot2(tcp_yaw - jnp.pi / 2, jnp.stack([self._side(mode), 0.0]))
        return obj_xy(objects, 1) + off, tcp_yaw

    def _instance(self, ox, oy, oyaw, gx, gy, gyaw):
        return {"free": {"ring": (ox, oy, jnp.asarray(0.006), oyaw)}, "static": {"post": (gx, gy, gyaw)}}

    # the post goes through the ring's 5.6 cm opening: in the ring's frame the post axis lies within
    # inner half-side 2.8 cm - post half-width 0.8 cm (+ 2 mm of contact softness) on both axes
    post_in_opening = 0.028 - 0.008 + 0.002

    def _success(self, data, info):
        r, p = self._pos(data, "ring"), self._pos(data, "post")
        ring_yaw = quat_yaw(data.xquat[self._body_id["ring"]])
        post_in_ring = rot2(-ring_yaw, p[0:2] - r[0:2])
        around = jnp.all(jnp.abs(post_in_ring) < self.post_in_opening)
        hung = around & (r[2] < 0.03)
        return hung & self._fingers_open(data) & (self.tcp(data)[2] > 0.08)


class PressButtons(GantryEnv):
    """Press the first button, then the second. A press counts when the cap sinks 8 mm."""

    name = "press_buttons"
    xml = "press_buttons.xml"
    objects = (
        ObjectSpec("button_a", "button_first", (0.008, 0.008, 0.006), False),
        ObjectSpec("button_b", "button_second", (0.008, 0.008, 0.006), False),
    )
    kf_times = (0, 35, 55, 65, 85, 130, 150, 160, 180)
    default_episode_length = 220
    press_z = 0.033
    approach = 0.03
    pressed_q = -0.008

    def _setup(self):
        adr = lambda n: int(self.mj_model.joint(n).qposadr[0])
        self._btn_qadr = np.array([adr("button_a"), adr("button_b")])
        self._btn_xy_qadr = {n: (adr(f"{n}_x"), adr(f"{n}_y")) for n in ("button_a", "button_b")}

    def _sample_instance(self, key):
        cfg = self.config
        k = jax.random.split(key, 5)
        sign = jnp.where(jax.random.bernoulli(k[0]), 1.0, -1.0)
        ax = sign * _uniform(k[1], cfg.x_near, cfg.x_far)
        ay = _uniform(k[2], -cfg.y_range, cfg.y_range)
        bx = -sign * _uniform(k[3], cfg.x_near, cfg.x_far)
        by = _uniform(k[4], -cfg.y_range, cfg.y_range)
        qa, qb = self._btn_xy_qadr["button_a"], self._btn_xy_qadr["button_b"]
        return {"free": {}, "static": {}, "qpos": {qa[0]: ax, qa[1]: ay, qb[0]: bx, qb[1]: by}}

    def _keyframes(self, step, proprio, objects, mode):
        a, b = obj_xy(objects, 0), obj_xy(objects, 1)
        side = jnp.where(mode > 0, 1.0, -1.0)
        app = jnp.array([self.approach, 0.0]) * side
        home = jnp.asarray(self.home, jnp.float32)
        return jnp.stack(
            [
                kf(home[0:2], home[2], 0.0, 1.0),
                kf(a + app, ABOVE_Z, 0.0, 1.0),
                kf(a, self.press_z, 0.0, 1.0),
                kf(a, self.press_z, 0.0, 1.0),
                kf(a, ABOVE_Z, 0.0, 1.0),
                kf(b - app, ABOVE_Z, 0.0, 1.0),
                kf(b, self.press_z, 0.0, 1.0),
                kf(b, self.press_z, 0.0, 1.0),
                kf(b, ABOVE_Z, 0.0, 1.0),
            ]
        )

    def _init_task_info(self, data):
        return {"pressed": jnp.zeros((2,), jnp.bool_), "wrong_order": jnp.zeros((), jnp.bool_)}

    def _update_task_info(self, data, info):
        down = data.qpos[self._btn_qadr] < self.pressed_q
        pressed = info["pressed"]
        wrong = info["wrong_order"] | (down[1] & ~pressed[0])
        pressed_a = pressed[0] | down[0]
        pressed_b = pressed[1] | (down[1] & pressed[0])
        return {"pressed": jnp.stack([pressed_a, pressed_b]), "wrong_order": wrong}

    def _success(self, data, info):
        up = self.tcp(data)[2] > 0.06
        return info["pressed"][0] & info["pressed"][1] & ~info["wrong_order"] & up


TASKS = {c.name: c for c in (PlacePad, StackBlocks, PegInsert, PutInBasket, PressButtons, HangRing)}
