"""Kernel benchmark: every decplm kernel family against an equivalent vectorized PyTorch implementation.

For each device, world count (default 256, 1024, 4096, 16384) and robot count (2, 10) it builds one seeded
random workload, checks that Warp and torch agree (to ~1e-5, random streams included: the torch version
reimplements Warp's PCG hash), then times each family and the whole per-step pipeline: Warp eager, torch
eager and, on CUDA, both captured in a CUDA graph. Every timing warms up first and synchronizes the device
before the clock stops. Throughput is bytes moved (arrays read + written, counted once) per second, set
against the device's measured device-to-device copy bandwidth.

Run through the CLI: ``decplm bench kernels --device cuda --worlds 256,1024 --json OUT.json`` (a Markdown
table is written beside the JSON).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import torch
import warp as wp

from decplm.benchmark_results import results_writer
from decplm.kernels import commands, constellation, observations, randomization, rewards, state, terminations

DEFAULT_WORLD_COUNTS = [256, 1024, 4096, 16384]
ROBOT_COUNTS = [2, 10]
JOINTS, ACTIONS, LINKS = 18, 9, 7
BODIES_PER_ROBOT = 9
TOLERANCE = 1e-5
"""Agreement required between Warp and torch, relative to each output's scale (max |Δ| / max(1, max |x|))."""
TIMING_BUDGET_S = 0.25
"""Wall time spent timing one (family, implementation); the iteration count adapts to it."""

MASK32 = 0xFFFFFFFF


# ----------------------------------------------------------------------------------------------------
# torch equivalents (float32, (..., 7) transforms: position then quaternion xyzw)
# ----------------------------------------------------------------------------------------------------


def t_quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    ax, ay, az, aw = a.unbind(-1)
    bx, by, bz, bw = b.unbind(-1)
    return torch.stack(
        [aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
         aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz], -1)


def t_conj(q: torch.Tensor) -> torch.Tensor:
    return torch.cat([-q[..., :3], q[..., 3:]], -1)


def t_rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    shape = torch.broadcast_shapes(q.shape[:-1], v.shape[:-1])
    q, v = q.expand(*shape, 4), v.expand(*shape, 3)
    xyz, w = q[..., :3], q[..., 3:]
    t = 2.0 * torch.cross(xyz, v, dim=-1)
    return v + w * t + torch.cross(xyz, t, dim=-1)


def t_rotate_inv(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    return t_rotate(t_conj(q), v)


def t_tf_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.cat([a[..., :3] + t_rotate(a[..., 3:], b[..., :3]), t_quat_mul(a[..., 3:], b[..., 3:])], -1)


def t_tf_inv(a: torch.Tensor) -> torch.Tensor:
    q = t_conj(a[..., 3:])
    return torch.cat([-t_rotate(q, a[..., :3]), q], -1)


def t_tf_point(a: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    return a[..., :3] + t_rotate(a[..., 3:], p)


def t_axis_unit(axis: int, like: torch.Tensor) -> torch.Tensor:
    """The unit vector along ``axis``, on ``like``'s device, without a host-to-device copy (CUDA-graph safe)."""
    return torch.eye(3, device=like.device, dtype=like.dtype)[axis]


def t_axis(q: torch.Tensor, axis: int) -> torch.Tensor:
    return t_rotate(q, t_axis_unit(axis, q).expand(*q.shape[:-1], 3))


def t_yaw(q: torch.Tensor) -> torch.Tensor:
    x, z = t_axis(q, 0), t_axis(q, 2)
    fallback = -z * torch.sign(x[..., 2:3])
    horizontal = torch.hypot(x[..., 0], x[..., 1])
    return torch.where(horizontal < 1e-6, torch.atan2(fallback[..., 1], fallback[..., 0]), torch.atan2(x[..., 1], x[..., 0]))


def t_rotate_planar(yaw: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(yaw), torch.sin(yaw)
    return torch.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1], v[..., 2]], -1)


def t_canonical(pose: torch.Tensor) -> torch.Tensor:
    sign = torch.where(pose[..., 6:7] < 0.0, -1.0, 1.0)
    return torch.cat([pose[..., :3], pose[..., 3:] * sign], -1)


def t_pcg(s: torch.Tensor) -> torch.Tensor:
    b = (s * 747796405 + 2891336453) & MASK32
    c = (((b >> ((b >> 28) + 4)) ^ b) * 277803737) & MASK32
    return ((c >> 22) ^ c) & MASK32


def t_stream(seed: int, step: torch.Tensor, items: torch.Tensor) -> torch.Tensor:
    step_state = t_pcg(t_pcg(((seed & MASK32) + t_pcg(step & MASK32)) & MASK32))
    return t_pcg((step_state + t_pcg(items & MASK32)) & MASK32)


class TorchStream:
    """Warp's randf / randn for a tensor of per-item states."""

    def __init__(self, state: torch.Tensor):
        self.state = state

    def randf(self, low: float = 0.0, high: float = 1.0) -> torch.Tensor:
        self.state = t_pcg(self.state)
        return (high - low) * ((self.state >> 8).to(torch.float32) * (1.0 / 16777216.0)) + low

    def randn(self) -> torch.Tensor:
        u1, u2 = self.randf(), self.randf()
        return torch.sqrt(-2.0 * torch.log(u1 + 5.96e-8)) * torch.cos(2.0 * math.pi * u2)


# ----------------------------------------------------------------------------------------------------
# workload
# ----------------------------------------------------------------------------------------------------


def _transforms(rng: np.random.Generator, shape: tuple[int, ...], scale: float = 1.0) -> np.ndarray:
    q = rng.normal(size=(*shape, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return np.concatenate([rng.uniform(-scale, scale, size=(*shape, 3)), q], -1).astype(np.float32)


class Family(NamedTuple):
    """One kernel family: a Warp and a torch callable over the same inputs, outputs to compare, bytes moved."""

    name: str
    warp_step: Callable[[], None]
    torch_step: Callable[[], None]
    outputs: list[tuple[str, wp.array, Callable[[], torch.Tensor]]]
    bytes_moved: int


def _nbytes(*arrays) -> int:
    return int(sum(a.capacity if isinstance(a, wp.array) else a.numel() * a.element_size() for a in arrays))


def build_workload(world_count: int, robot_count: int, wp_device: str, torch_device: str, seed: int = 0) -> list[Family]:
    rng = np.random.default_rng(seed + world_count * 31 + robot_count)
    W, R = world_count, robot_count
    B = W * (R * BODIES_PER_ROBOT + 1)
    # pad_force, pad_force_excess and robot_clearance are off by default (the paper's terms); on here, so the torch
    # reference checks them.
    reward_config = rewards.RewardConfig(pad_force=rewards.RewardTerm(1.0, start_time=3.0, phases=(2, 3)),
                                         pad_force_excess=rewards.RewardTerm(0.5, start_time=3.0, phases=(2, 3)),
                                         robot_clearance=rewards.RewardTerm(1.0))
    obs_config = observations.ObservationConfig()
    noise_std = observations.ObservationNoiseConfig().channel_std()
    timeline = commands.CommandTimeline()
    term_config = terminations.TerminationConfig()
    rand_config = randomization.RandomizationConfig()
    geometry = constellation.ConstellationConfig()
    dt = reward_config.control_dt
    phase = 3

    host = {
        "body_q": _transforms(rng, (B,)),
        "body_qd": rng.normal(size=(B, 6)).astype(np.float32),
        "joint_q": rng.normal(size=W * R * JOINTS).astype(np.float32),
        "joint_qd": rng.normal(size=W * R * JOINTS).astype(np.float32),
        "joint_tau": rng.normal(scale=5.0, size=W * R * JOINTS).astype(np.float32),
        "base_index": (np.arange(W * R).reshape(W, R) * BODIES_PER_ROBOT).astype(np.int32),
        "pad_index": (np.arange(W * R).reshape(W, R) * BODIES_PER_ROBOT + BODIES_PER_ROBOT - 1).astype(np.int32),
        "payload_index": (W * R * BODIES_PER_ROBOT + np.arange(W)).astype(np.int32),
        "joint_start": (np.arange(W * R).reshape(W, R) * JOINTS).astype(np.int32),
        "pl_T_cf": _transforms(rng, (W, R), 0.5),
        "cf_T_base": _transforms(rng, (W, R), 0.5),
        "target": _transforms(rng, (W,), 0.5),
        "held_commands": rng.uniform(-0.4, 0.4, size=(W, 4)).astype(np.float32),
        "episode_time": rng.uniform(0.0, 14.0, size=W).astype(np.float32),
        "episode_step": rng.integers(0, 700, size=W).astype(np.int32),
        "rest_height": rng.uniform(0.2, 0.4, size=W).astype(np.float32),
        "in_contact": (rng.uniform(size=(W, R)) < 0.6).astype(np.int32),
        "established": (rng.uniform(size=(W, R)) < 0.6).astype(np.int32),
        "pad_force": rng.uniform(0.0, 90.0, size=(W, R)).astype(np.float32),
        "hold_force": rng.uniform(5.0, 40.0, size=W).astype(np.float32),
        "robot_gap": rng.uniform(0.0, 0.2, size=(W, R)).astype(np.float32),
        "prev_qd": rng.normal(size=(W, R, JOINTS)).astype(np.float32),
        "actions": rng.normal(size=(W, R, ACTIONS)).astype(np.float32),
        "prev_actions": rng.normal(size=(W, R, ACTIONS)).astype(np.float32),
        "prev_payload_qd": rng.normal(size=(W, 6)).astype(np.float32),
        "nominal_q": rng.normal(size=JOINTS).astype(np.float32),
        "held_cf": _transforms(rng, (W, R)),
        "held_world_cf": _transforms(rng, (W, R)),
        "reset_mask": (rng.uniform(size=W) < 0.05).astype(np.int32),
        "body_world": np.concatenate([np.repeat(np.arange(W), R * BODIES_PER_ROBOT), np.arange(W)]).astype(np.int32),
    }
    pad_offset = wp.transform(wp.vec3(0.05, 0.0, 0.0), wp.quat_identity())
    pad_offset_np = np.array([0.05, 0, 0, 0, 0, 0, 1], dtype=np.float32)

    dtypes = {"body_q": wp.transform, "body_qd": wp.spatial_vector, "pl_T_cf": wp.transform, "cf_T_base": wp.transform,
              "target": wp.transform, "held_commands": wp.vec4, "prev_payload_qd": wp.spatial_vector, "held_cf": wp.transform,
              "held_world_cf": wp.transform}
    a = {k: wp.array(v, dtype=dtypes.get(k, wp.int32 if v.dtype == np.int32 else float), device=wp_device) for k, v in host.items()}
    t = {k: torch.from_numpy(v.astype(np.int64) if v.dtype == np.int32 else v).to(torch_device) for k, v in host.items()}

    def wempty(shape, dtype=float):
        return wp.zeros(shape, dtype=dtype, device=wp_device)

    step_counter_wp = wp.array([5], dtype=wp.int32, device=wp_device)
    step_counter_t = torch.tensor([5], dtype=torch.int64, device=torch_device)
    term_weights = wempty(rewards.TERM_COUNT)
    term_windows = wempty(rewards.TERM_COUNT, wp.vec2)
    rewards.write_reward_term_tables(reward_config, phase, term_weights, term_windows)
    weights_t = torch.from_numpy(reward_config.weights_in_phase(phase)).to(torch_device)
    windows_t = torch.from_numpy(reward_config.windows).to(torch_device)

    # Warp outputs ------------------------------------------------------------------------------------
    o = {
        "base": wempty((W, R), wp.transform), "pad": wempty((W, R), wp.transform), "base_qd": wempty((W, R), wp.spatial_vector),
        "payload": wempty(W, wp.transform), "payload_qd": wempty(W, wp.spatial_vector),
        "q": wempty((W, R, JOINTS)), "qd": wempty((W, R, JOINTS)), "tau": wempty((W, R, JOINTS)),
        "active": wempty(W, wp.vec4), "cf_cmd": wempty((W, R), wp.vec4),
        "cf_world": wempty((W, R), wp.transform), "pad_points": wempty((W, R, geometry.contact_point_count), wp.vec3),
        "cf_points": wempty((W, R, geometry.contact_point_count), wp.vec3), "base_points": wempty((W, R, 3), wp.vec3),
        "base_targets": wempty((W, R, 3), wp.vec3), "contact_distance": wempty((W, R)), "base_distance": wempty((W, R)),
        "terms": wempty((W, R, rewards.TERM_COUNT)), "total": wempty((W, R)),
        "actor": wempty((W, R, observations.ACTOR_OBSERVATION_SIZE)), "actor_noisy": wempty((W, R, observations.ACTOR_OBSERVATION_SIZE)),
        "critic": wempty((W, R, observations.critic_observation_size(R))),
        "dropped": wempty(W, wp.int32), "fallen": wempty((W, R), wp.int32), "terminated": wempty(W, wp.int32),
        "truncated": wempty(W, wp.int32), "unstable": wempty(W, wp.int32),
        "mass": wempty(W), "friction": wempty(W), "pl_force": wempty(W, wp.vec3), "pl_torque": wempty(W, wp.vec3),
        "link_scale": wempty((W, R, LINKS)), "com": wempty((W, R), wp.vec3), "gains": wempty((W, R), wp.vec2),
        "b_force": wempty((W, R), wp.vec3), "b_torque": wempty((W, R), wp.vec3), "pose_offset": wempty((W, R), wp.vec3),
        "noisy_actions": wempty((W, R, ACTIONS)), "action_noise": wp.zeros((W, R, ACTIONS), dtype=float, device=wp_device),
    }
    world_origin = wempty(W, wp.vec3)
    noise_std_wp = wp.array(noise_std, dtype=float, device=wp_device)
    noise_std_t = torch.from_numpy(noise_std).to(torch_device)
    target0_wp, held0_wp = wp.clone(a["target"]), wp.clone(a["held_cf"])

    # Torch outputs (a dict filled by the torch steps) --------------------------------------------------
    r: dict[str, torch.Tensor] = {}
    target_t, held_t = t["target"].clone(), t["held_cf"].clone()
    target0_t, held0_t = t["target"].clone(), t["held_cf"].clone()

    # state -----------------------------------------------------------------------------------------
    def warp_state():
        # The environment's fused gather (one launch), plus the torques the rewards read (the environment
        # estimates those from its PD law; a gather stands in for that here, on both sides).
        state.gather_team_state(
            a["body_q"], a["body_qd"], a["joint_q"], a["joint_qd"], a["base_index"], a["pad_index"], a["payload_index"],
            a["joint_start"], a["joint_start"], pad_offset,
            o["base"], o["base_qd"], o["pad"], o["payload"], o["payload_qd"], o["q"], o["qd"],
        )
        state.gather_joint_values(a["joint_tau"], a["joint_start"], o["tau"])

    joint_range = torch.arange(JOINTS, device=torch_device)
    pad_offset_t = torch.from_numpy(pad_offset_np).to(torch_device)

    def torch_state():
        r["base"] = t["body_q"][t["base_index"]]
        r["pad"] = t_tf_mul(t["body_q"][t["pad_index"]], pad_offset_t)
        r["base_qd"] = t["body_qd"][t["base_index"]]
        r["payload"] = t["body_q"][t["payload_index"]]
        r["payload_qd"] = t["body_qd"][t["payload_index"]]
        flat_index = t["joint_start"][..., None] + joint_range
        r["q"], r["qd"], r["tau"] = t["joint_q"][flat_index], t["joint_qd"][flat_index], t["joint_tau"][flat_index]

    # commands --------------------------------------------------------------------------------------
    def warp_commands():
        commands.compute_active_commands(a["held_commands"], a["episode_time"], timeline, o["active"])
        commands.compute_contact_frame_commands(o["active"], a["pl_T_cf"], o["cf_cmd"])
        commands.integrate_target_payload_poses(o["active"], a["rest_height"], dt, a["target"], timeline.lift_rate)

    def torch_commands():
        nonlocal target_t
        cmd, time_ = t["held_commands"], t["episode_time"]
        move = (time_ >= timeline.move_start_time).to(cmd.dtype)[:, None]
        lift = (time_ >= timeline.lift_start_time).to(cmd.dtype)[:, None]
        active = torch.cat([cmd[:, :3] * move, cmd[:, 3:] * lift], -1)
        offset = t["pl_T_cf"][..., :3]
        w_z = active[:, None, 2]
        velocity = torch.stack([active[:, None, 0] - w_z * offset[..., 1], active[:, None, 1] + w_z * offset[..., 0], torch.zeros_like(w_z.expand_as(offset[..., 0]))], -1)
        v_cf = t_rotate_planar(-t_yaw(t["pl_T_cf"][..., 3:]), velocity)
        r["active"] = active
        r["cf_cmd"] = torch.stack([v_cf[..., 0], v_cf[..., 1], w_z.expand_as(v_cf[..., 0]), active[:, None, 3] + offset[..., 2]], -1)
        yaw = t_yaw(target_t[:, 3:])
        v = t_rotate_planar(yaw, torch.stack([active[:, 0], active[:, 1], torch.zeros_like(active[:, 0])], -1))
        half = 0.5 * active[:, 2] * dt
        dq = torch.stack([torch.zeros_like(half), torch.zeros_like(half), torch.sin(half), torch.cos(half)], -1)
        q = t_quat_mul(dq, target_t[:, 3:])
        q = q / torch.linalg.norm(q, dim=-1, keepdim=True)
        step = timeline.lift_rate * dt
        height = torch.clamp(t["rest_height"] + active[:, 3], target_t[:, 2] - step, target_t[:, 2] + step)
        position = torch.stack([target_t[:, 0] + v[:, 0] * dt, target_t[:, 1] + v[:, 1] * dt, height], -1)
        target_t = torch.cat([position, q], -1)
        r["target"] = target_t

    # constellation ---------------------------------------------------------------------------------
    def warp_constellation():
        constellation.compute_contact_frame_world_poses(o["payload"], a["pl_T_cf"], o["cf_world"])
        constellation.compute_contact_constellation_points(o["pad"], geometry, o["pad_points"])
        constellation.compute_contact_constellation_points(o["cf_world"], geometry, o["cf_points"])
        constellation.compute_constellation_distances(o["pad_points"], o["cf_points"], o["contact_distance"])
        constellation.compute_base_constellation_points(o["base"], geometry, o["base_points"])
        constellation.compute_base_constellation_targets(a["target"], a["pl_T_cf"], a["cf_T_base"], geometry, o["base_targets"])
        constellation.compute_constellation_distances(o["base_points"], o["base_targets"], o["base_distance"])

    contact_offsets = torch.zeros(geometry.contact_point_count, 3, device=torch_device)
    contact_offsets[:, 0] = torch.arange(geometry.contact_point_count, device=torch_device) * geometry.contact_point_spacing
    h = 0.5 * geometry.base_cube_edge
    corners = torch.tensor([[h, h, h], [-h, h, h], [h, -h, h]], device=torch_device)

    def torch_constellation():
        cf = t_tf_mul(r["payload"][:, None], t["pl_T_cf"])
        pad_points = t_tf_point(r["pad"][..., None, :], contact_offsets)
        cf_points = t_tf_point(cf[..., None, :], contact_offsets)
        r["contact_distance"] = ((pad_points - cf_points) ** 2).sum(-1).mean(-1)
        base_target = t_tf_mul(t_tf_mul(target_t[:, None], t["pl_T_cf"]), t["cf_T_base"])
        base_points = t_tf_point(r["base"][..., None, :], corners)
        r["base_distance"] = ((base_points - t_tf_point(base_target[..., None, :], corners)) ** 2).sum(-1).mean(-1)

    # rewards ---------------------------------------------------------------------------------------
    def warp_rewards():
        rewards.compute_reward_terms(
            o["pad"], o["base"], o["payload"], a["target"], a["pl_T_cf"], a["cf_T_base"], a["in_contact"], a["established"],
            a["pad_force"], a["hold_force"], a["robot_gap"], o["tau"], o["qd"], a["prev_qd"], a["actions"], a["prev_actions"], o["payload_qd"],
            a["prev_payload_qd"], o["active"], a["episode_time"], term_weights, term_windows, reward_config, o["terms"], o["total"],
        )

    def torch_rewards():
        cfg = reward_config
        payload, pad, base = r["payload"], r["pad"], r["base"]
        cf = t_tf_mul(payload[:, None], t["pl_T_cf"])
        base_target = t_tf_mul(t_tf_mul(target_t[:, None], t["pl_T_cf"]), t["cf_T_base"])
        contact_d = ((t_tf_point(pad[..., None, :], contact_offsets) - t_tf_point(cf[..., None, :], contact_offsets)) ** 2).sum(-1).mean(-1)
        base_d = ((t_tf_point(base[..., None, :], corners) - t_tf_point(base_target[..., None, :], corners)) ** 2).sum(-1).mean(-1)
        rel = t_quat_mul(t_conj(base[..., 3:]), base_target[..., 3:])
        base_angle = 2.0 * torch.acos(torch.clamp(rel[..., 3].abs(), max=1.0))
        active = r["active"]
        q_pl = payload[:, 3:]
        lin, ang = r["payload_qd"][:, :3], r["payload_qd"][:, 3:]
        lin_h = t_rotate_planar(-t_yaw(q_pl), lin)
        height_error = payload[:, 2] - target_t[:, 2]
        v_err = (lin_h[:, 0] - active[:, 0]) ** 2 + (lin_h[:, 1] - active[:, 1]) ** 2
        yaw_err = ang[:, 2] - active[:, 2]
        accel = (((r["payload_qd"] - t["prev_payload_qd"]) / dt) ** 2).sum(-1)
        g = t_rotate_inv(q_pl, -t_axis_unit(2, lin).expand_as(lin))
        local = t_tf_point(t_tf_inv(cf), pad[..., :3])
        tangential = torch.hypot(local[..., 1], local[..., 2])
        touching = t["in_contact"] != 0
        per_world = lambda v: v[:, None].expand(W, R)
        raw = [
            -contact_d, -base_d, -((pad[..., :3] - cf[..., :3]) ** 2).sum(-1),
            -(1.0 - (t_axis(pad[..., 3:], 0) * t_axis(cf[..., 3:], 0)).sum(-1)),
            -((base[..., :3] - base_target[..., :3]) ** 2).sum(-1), -(base_angle**2), touching.float(),
            per_world(torch.exp(-(height_error**2) / cfg.height_sigma**2)),
            per_world(torch.exp(-v_err / cfg.linear_velocity_sigma**2)),
            per_world(torch.exp(-(yaw_err**2) / cfg.yaw_rate_sigma**2)),
            -(r["tau"] ** 2).sum(-1), -(r["qd"] ** 2).sum(-1), -(((r["qd"] - t["prev_qd"]) / dt) ** 2).sum(-1),
            -((t["actions"] - t["prev_actions"]) ** 2).sum(-1), -(r["qd"][..., :12] ** 2).sum(-1),
            per_world(-(g[:, 0] ** 2 + g[:, 1] ** 2)), per_world(-accel),
            torch.where(touching & (tangential > cfg.contact_region_radius), -1.0, 0.0),
            torch.where((t["established"] != 0) & ~touching, -1.0, 0.0),
            torch.where(touching, torch.clamp(t["pad_force"] / cfg.pad_force_target, max=1.0), 0.0),
            torch.where(touching, -torch.clamp(t["pad_force"] / (cfg.pad_force_excess_margin * t["hold_force"][:, None]) - 1.0, min=0.0), 0.0),
            -torch.clamp(1.0 - t["robot_gap"] / cfg.robot_clearance_distance, min=0.0),
            torch.zeros_like(tangential),  # termination: written after the terminations are known, as the kernel does
        ]
        raw_t = torch.stack(raw, -1)
        time_ = t["episode_time"][:, None, None]
        active_mask = (weights_t != 0) & (time_ >= windows_t[:, 0]) & (time_ < windows_t[:, 1])
        r["terms"] = torch.where(active_mask, raw_t, 0.0)
        r["total"] = (r["terms"] * weights_t).sum(-1)

    # observations ----------------------------------------------------------------------------------
    def warp_observations():
        observations.update_held_contact_frame_poses(o["base"], o["payload"], a["pl_T_cf"], a["episode_step"], obs_config, a["held_cf"],
                                                     a["held_world_cf"], timeline.lift_start_time)
        observations.assemble_actor_observations(
            o["base"], o["base_qd"], o["q"], a["nominal_q"], o["qd"], a["held_cf"], o["cf_cmd"], a["episode_time"],
            a["prev_actions"], obs_config, o["actor"],
        )
        observations.add_observation_noise(o["actor"], noise_std_wp, 3, step_counter_wp, o["actor_noisy"])
        observations.assemble_critic_observations(o["actor"], o["payload"], a["target"], o["payload_qd"], o["critic"])

    period = obs_config.contact_frame_update_period
    robot_items = torch.arange(W * R, device=torch_device)
    cyclic = (torch.arange(R, device=torch_device)[:, None] + torch.arange(R, device=torch_device)[None, :]) % R

    def torch_observations():
        nonlocal held_t
        base, q_base = r["base"], r["base"][..., 3:]
        step = t["episode_step"]
        due = (step == 0) | ((step % period == 0) if period > 0 else torch.zeros_like(step, dtype=torch.bool))
        fresh = t_tf_mul(t_tf_inv(base), t_tf_mul(r["payload"][:, None], t["pl_T_cf"]))
        held_t = torch.where(due[:, None, None], fresh, held_t)
        time_ = t["episode_time"]
        shown = (time_ < obs_config.visible_time)[:, None, None]
        gravity = t_rotate_inv(q_base, -t_axis_unit(2, q_base).expand(W, R, 3))
        actor = torch.cat([
            t_rotate_inv(q_base, r["base_qd"][..., :3]), t_rotate_inv(q_base, r["base_qd"][..., 3:]), gravity,
            r["q"] - t["nominal_q"], r["qd"], torch.where(shown, t_canonical(held_t), 0.0), r["cf_cmd"],
            torch.clamp(time_, 0.0, obs_config.t_sync_clip)[:, None, None].expand(W, R, 1), t["prev_actions"],
        ], -1)
        stream = TorchStream(t_stream(3, step_counter_t, robot_items))
        noise = torch.stack([stream.randn() for _ in range(actor.shape[-1])], -1).reshape(actor.shape)
        r["actor"], r["actor_noisy"], r["held_cf"] = actor, actor + noise_std_t * noise, held_t
        payload = r["payload"]
        privileged = torch.cat([
            t_canonical(t_tf_mul(t_tf_inv(target_t), payload)), t_rotate_inv(payload[:, 3:], r["payload_qd"][:, :3]),
            t_rotate_inv(payload[:, 3:], r["payload_qd"][:, 3:]),
        ], -1)
        r["critic"] = torch.cat([actor[:, cyclic].reshape(W, R, -1), privileged[:, None].expand(W, R, -1)], -1)

    # terminations ----------------------------------------------------------------------------------
    def warp_terminations():
        terminations.compute_terminations(o["payload"], a["rest_height"], o["active"], o["base"], a["episode_time"], term_config,
                                          o["dropped"], o["fallen"], o["terminated"], o["truncated"])
        terminations.detect_unstable_worlds(a["body_q"], a["body_qd"], a["body_world"], world_origin, term_config, o["unstable"])

    def t_tilt(q):
        return torch.acos(torch.clamp(t_axis(q, 2)[..., 2], -1.0, 1.0))

    def torch_terminations():
        c = term_config
        payload, base, time_ = r["payload"], r["base"], t["episode_time"]
        height = payload[:, 2] - t["rest_height"]
        dropped = (t_tilt(payload[:, 3:]) > c.max_payload_tilt) | ((time_ >= c.height_check_time) & (r["active"][:, 3] - height > c.max_height_deficit))
        fallen = (base[..., 2] < c.min_base_height) | (t_tilt(base[..., 3:]) > c.max_base_tilt)
        terminated = dropped | fallen.any(-1)
        r["dropped"], r["fallen"], r["terminated"] = dropped.int(), fallen.int(), terminated.int()
        r["truncated"] = (~terminated & (time_ >= c.episode_length)).int()
        q, qd = t["body_q"], t["body_qd"]
        finite = torch.isfinite(q).all(-1) & torch.isfinite(qd).all(-1)
        exploding = ~finite | (torch.linalg.norm(qd[:, :3], dim=-1) > c.max_body_speed) | (torch.linalg.norm(qd[:, 3:], dim=-1) > c.max_body_speed) | (torch.linalg.norm(q[:, :3], dim=-1) > c.max_body_distance)
        unstable = torch.zeros(W, dtype=torch.int64, device=torch_device)
        r["unstable"] = unstable.index_put_((t["body_world"],), exploding.long(), accumulate=True).clamp_(max=1).int()

    # randomization ---------------------------------------------------------------------------------
    rand_outputs = ["mass", "friction", "pl_force", "pl_torque", "link_scale", "com", "gains", "b_force", "b_torque", "pose_offset"]

    def warp_randomization():
        randomization.sample_world_randomization(a["reset_mask"], 4, step_counter_wp, rand_config, *(o[k] for k in rand_outputs))
        randomization.add_action_noise(a["actions"], rand_config.action_noise_std, 4, step_counter_wp, o["noisy_actions"],
                                       episode_step=a["episode_step"], noise=o["action_noise"])

    world_items = torch.arange(W, device=torch_device)

    def torch_randomization():
        c = rand_config
        s = TorchStream(t_stream(4, step_counter_t, world_items))
        sym = lambda half: s.randf(-half, half)
        mask = t["reset_mask"] != 0
        drawn = {"mass": s.randf(*c.payload_mass_range), "friction": s.randf(*c.friction_range),
                 "pl_force": torch.stack([sym(c.payload_force) for _ in range(3)], -1),
                 "pl_torque": torch.stack([sym(c.payload_torque) for _ in range(3)], -1)}
        per_robot: dict[str, list] = {k: [] for k in rand_outputs[4:]}
        for _ in range(R):
            per_robot["link_scale"].append(torch.stack([s.randf(*c.link_mass_scale_range) for _ in range(LINKS)], -1))
            per_robot["com"].append(torch.stack([sym(hh) for hh in c.base_com_offset], -1))
            per_robot["gains"].append(torch.stack([s.randf(*c.kp_scale_range), s.randf(*c.kd_scale_range)], -1))
            per_robot["b_force"].append(torch.stack([sym(c.base_force) for _ in range(3)], -1))
            per_robot["b_torque"].append(torch.stack([sym(c.base_torque) for _ in range(3)], -1))
            per_robot["pose_offset"].append(torch.stack([s.randf(-c.initial_position_offset, 0.0), sym(c.initial_position_offset), sym(c.initial_yaw_offset)], -1))
        drawn.update({k: torch.stack(v, 1) for k, v in per_robot.items()})
        for k, v in drawn.items():  # worlds that do not reset keep their values (zeros here)
            m = mask.view(W, *([1] * (v.dim() - 1)))
            r[k] = torch.where(m, v, r.get(k, torch.zeros_like(v)))
        stream = TorchStream(t_stream(4, step_counter_t, robot_items))
        noise = torch.stack([stream.randn() for _ in range(ACTIONS)], -1).reshape(W, R, ACTIONS)
        r["noisy_actions"] = t["actions"] + c.action_noise_std * noise

    families = [
        Family("state", warp_state, torch_state,
               [(k, o[k], lambda k=k: r[k]) for k in ("base", "pad", "base_qd", "payload", "payload_qd", "q", "qd", "tau")],
               _nbytes(*(o[k] for k in ("base", "pad", "base_qd", "payload", "payload_qd", "q", "qd", "tau"))) * 2),
        Family("commands", warp_commands, torch_commands,
               [(k, o[k] if k != "target" else a["target"], lambda k=k: r[k]) for k in ("active", "cf_cmd", "target")],
               _nbytes(a["held_commands"], a["episode_time"], o["active"], a["pl_T_cf"], o["cf_cmd"], a["rest_height"]) + 2 * _nbytes(a["target"])),
        Family("constellation", warp_constellation, torch_constellation,
               [(k, o[k], lambda k=k: r[k]) for k in ("contact_distance", "base_distance")],
               _nbytes(o["payload"], a["pl_T_cf"], o["cf_world"], o["pad"], o["base"], a["target"], a["cf_T_base"], o["contact_distance"], o["base_distance"])
               + 2 * _nbytes(o["pad_points"], o["cf_points"], o["base_points"], o["base_targets"])),
        Family("rewards", warp_rewards, torch_rewards, [(k, o[k], lambda k=k: r[k]) for k in ("terms", "total")],
               _nbytes(o["pad"], o["base"], o["payload"], a["target"], a["pl_T_cf"], a["cf_T_base"], a["in_contact"], a["established"], a["pad_force"],
                       a["hold_force"], a["robot_gap"], o["tau"], o["qd"], a["prev_qd"], a["actions"], a["prev_actions"], o["payload_qd"], a["prev_payload_qd"], o["active"],
                       a["episode_time"], o["terms"], o["total"])),
        Family("observations", warp_observations, torch_observations,
               [(k, o[k] if k != "held_cf" else a["held_cf"], lambda k=k: r[k]) for k in ("held_cf", "actor", "actor_noisy", "critic")],
               _nbytes(o["base"], o["payload"], a["pl_T_cf"], a["episode_step"], o["base_qd"], o["q"], o["qd"], o["cf_cmd"], a["episode_time"],
                       a["prev_actions"], o["critic"], o["payload_qd"], a["target"], a["held_world_cf"]) + 2 * _nbytes(a["held_cf"])
               + 3 * _nbytes(o["actor"])),
        Family("terminations", warp_terminations, torch_terminations,
               [(k, o[k], lambda k=k: r[k]) for k in ("dropped", "fallen", "terminated", "truncated", "unstable")],
               _nbytes(o["payload"], a["rest_height"], o["active"], o["base"], a["episode_time"], o["dropped"], o["fallen"], o["terminated"],
                       o["truncated"], a["body_q"], a["body_qd"], a["body_world"], o["unstable"])),
        Family("randomization", warp_randomization, torch_randomization,
               [(k, o[k], lambda k=k: r[k]) for k in rand_outputs + ["noisy_actions"]],
               _nbytes(a["reset_mask"], a["actions"], *(o[k] for k in rand_outputs + ["noisy_actions"]))),
    ]

    def reset_in_place_state():
        wp.copy(a["target"], target0_wp)
        wp.copy(a["held_cf"], held0_wp)
        nonlocal target_t, held_t
        target_t, held_t = target0_t.clone(), held0_t.clone()

    stages = list(families)

    def warp_pipeline():
        for family in stages:
            family.warp_step()

    def torch_pipeline():
        for family in stages:
            family.torch_step()

    families.append(Family("pipeline", warp_pipeline, torch_pipeline, [], sum(f.bytes_moved for f in stages)))
    build_workload.reset_in_place_state = reset_in_place_state  # type: ignore[attr-defined]
    return families


# ----------------------------------------------------------------------------------------------------
# timing
# ----------------------------------------------------------------------------------------------------


def _sync(wp_device: str) -> None:
    wp.synchronize_device(wp_device)
    if wp_device.startswith("cuda"):
        torch.cuda.synchronize()


def _time(step: Callable[[], None], wp_device: str, blocks: int = 5) -> float:
    """Seconds per call: warm up, size blocks to fill the budget, synchronize, return the median block.

    The median of several blocks keeps a busy shared machine's hiccups out of the figure.
    """
    for _ in range(3):
        step()
    _sync(wp_device)
    start = time.perf_counter()
    step()
    _sync(wp_device)
    single = max(time.perf_counter() - start, 1e-7)
    iterations = int(min(1000, max(1, TIMING_BUDGET_S / blocks / single)))
    per_call = []
    for _ in range(blocks):
        _sync(wp_device)
        start = time.perf_counter()
        for _ in range(iterations):
            step()
        _sync(wp_device)
        per_call.append((time.perf_counter() - start) / iterations)
    return float(np.median(per_call))


def _warp_graph(step: Callable[[], None], wp_device: str) -> Callable[[], None]:
    step()  # warm-up: modules load before capture
    with wp.ScopedCapture(device=wp_device) as capture:
        step()
    return lambda: wp.capture_launch(capture.graph)


def _ms(seconds: float | None) -> str:
    return "n/a" if seconds is None else f"{seconds * 1e3:.3f}"


def _torch_graph(step: Callable[[], None]) -> Callable[[], None]:
    stream = torch.cuda.Stream()
    stream.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(stream):
        for _ in range(3):
            step()
    torch.cuda.current_stream().wait_stream(stream)
    graph = torch.cuda.CUDAGraph()
    with torch.cuda.graph(graph):
        step()
    return graph.replay


def copy_bandwidth(wp_device: str) -> float:
    """Measured device-to-device copy bandwidth [bytes/s] (bytes read + written)."""
    count = (64 if wp_device == "cpu" else 256) * 1024 * 1024 // 4
    source = wp.zeros(count, dtype=float, device=wp_device)
    target = wp.empty_like(source)
    seconds = _time(lambda: wp.copy(target, source), wp_device)
    return 2 * count * 4 / seconds


def _device_name(wp_device: str) -> str:
    from decplm.sim.devices import device_name

    return device_name(wp_device)


def _agreement(family: Family) -> float:
    """Largest |warp − torch| over the family's outputs, relative to max(1, |output|)."""
    worst = 0.0
    for _, warp_array, torch_value in family.outputs:
        w = warp_array.numpy().astype(np.float64).reshape(-1)
        t = torch_value().detach().cpu().numpy().astype(np.float64).reshape(-1)
        if warp_array.dtype in (wp.transform,) and w.size:
            # q and −q are one rotation: align the sign of each quaternion before comparing.
            w7, t7 = w.reshape(-1, 7), t.reshape(-1, 7)
            sign = np.where(np.sum(w7[:, 3:] * t7[:, 3:], -1, keepdims=True) < 0, -1.0, 1.0)
            w = np.concatenate([w7[:, :3], w7[:, 3:] * sign], -1).reshape(-1)
        worst = max(worst, float(np.max(np.abs(w - t)) / max(1.0, float(np.max(np.abs(t))))) if w.size else worst)
    return worst


def run(wp_device: str, world_counts: list[int], on_row=None) -> list[dict]:
    """Time every family at every size; ``on_row(rows)`` is called after each row (a cut-short run keeps its rows)."""
    torch_device = "cuda:" + wp_device.split(":")[1] if wp_device.startswith("cuda") else "cpu"
    on_cuda = wp_device.startswith("cuda")
    device_name = _device_name(wp_device)
    bandwidth = copy_bandwidth(wp_device)
    rows = []
    for world_count in world_counts:
        for robot_count in ROBOT_COUNTS:
            families = build_workload(world_count, robot_count, wp_device, torch_device)
            # Sanity first: one call of each family on both sides, from the same starting state.
            build_workload.reset_in_place_state()  # type: ignore[attr-defined]
            for family in families[:-1]:
                family.warp_step()
                family.torch_step()
            _sync(wp_device)
            for family in families:
                error = _agreement(family) if family.outputs else 0.0
                if error > TOLERANCE:
                    raise RuntimeError(f"{family.name}: warp and torch disagree by {error:.2e} at {world_count}x{robot_count}")
                row = {
                    "device": device_name, "warp_device": wp_device, "family": family.name, "world_count": world_count,
                    "robot_count": robot_count, "max_relative_error": error, "bytes_moved": family.bytes_moved,
                    "warp_s": _time(family.warp_step, wp_device), "torch_s": _time(family.torch_step, wp_device),
                    "copy_bandwidth_gbs": bandwidth / 1e9,
                }
                if on_cuda:
                    row["warp_graph_s"] = _time(_warp_graph(family.warp_step, wp_device), wp_device)
                    try:
                        row["torch_graph_s"] = _time(_torch_graph(family.torch_step), wp_device)
                    except RuntimeError as error_:  # a torch op that cannot be captured: say so, keep the other rows
                        row["torch_graph_s"], row["torch_graph_error"] = None, str(error_).splitlines()[0]
                row["warp_over_torch"] = row["warp_s"] / row["torch_s"]
                row["warp_bandwidth_gbs"] = family.bytes_moved / row["warp_s"] / 1e9
                row["warp_bandwidth_fraction"] = row["warp_bandwidth_gbs"] * 1e9 / bandwidth
                row["worlds_per_s"] = world_count / row["warp_s"]
                if on_cuda and row["torch_graph_s"] is not None:
                    row["warp_graph_over_torch_graph"] = row["warp_graph_s"] / row["torch_graph_s"]
                rows.append(row)
                if on_row is not None:
                    on_row(rows)
                graphs = (f"  graphs warp {row['warp_graph_s']*1e3:.3f} torch {_ms(row['torch_graph_s'])} ms"
                          if on_cuda else "")
                print(f"{family.name:14s} W={world_count:6d} R={robot_count:2d} warp {row['warp_s']*1e3:8.3f} ms  "
                      f"torch {row['torch_s']*1e3:8.3f} ms  ratio {row['warp_over_torch']:.3f}  "
                      f"{row['warp_bandwidth_gbs']:.2f} GB/s ({100*row['warp_bandwidth_fraction']:.1f}% of copy){graphs}", flush=True)
    return rows


def markdown(rows: list[dict]) -> str:
    on_cuda = any("warp_graph_s" in row for row in rows)
    header = ["family", "worlds", "robots", "warp [ms]", "torch [ms]", "warp/torch"]
    if on_cuda:
        header += ["warp graph [ms]", "torch graph [ms]", "graph ratio"]
    header += ["warp GB/s", "% of copy", "max rel. err"]
    lines = [
        f"# Kernel benchmark: {rows[0]['device']} ({rows[0]['warp_device']})",
        "",
        (
            f"Copy bandwidth (device-to-device, read + write): {rows[0]['copy_bandwidth_gbs']:.2f} GB/s. "
            "Ratios below 1 mean Warp is faster. `pipeline` is every family in step order."
        ),
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
    ]
    for row in rows:
        cells = [row["family"], str(row["world_count"]), str(row["robot_count"]), f"{row['warp_s']*1e3:.3f}",
                 f"{row['torch_s']*1e3:.3f}", f"{row['warp_over_torch']:.3f}"]
        if on_cuda:
            ratio = row.get("warp_graph_over_torch_graph")
            cells += [f"{row['warp_graph_s']*1e3:.3f}", _ms(row["torch_graph_s"]), "n/a" if ratio is None else f"{ratio:.3f}"]
        cells += [f"{row['warp_bandwidth_gbs']:.2f}", f"{100*row['warp_bandwidth_fraction']:.1f}", f"{row['max_relative_error']:.1e}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def run_from_cli(device: str | None, world_counts: list[int] | None, json_path: str) -> None:
    """Entry point of ``decplm bench kernels``.

    Args:
        device: ``cpu``, ``cuda`` or ``cuda:N``; default CUDA where present, else CPU.
        world_counts: world counts to sweep; default 256, 1024, 4096, 16384.
        json_path: output JSON (one row per family × world count × robot count); a ``.md`` table beside it.
    """
    from decplm.sim.devices import resolve_device

    wp.config.quiet = True
    device = resolve_device(device)
    if device == "cpu":
        torch.set_num_threads(os.cpu_count() or 1)
    write = results_writer(json_path, markdown, torch=torch.__version__, warp=wp.__version__)
    write(run(device, world_counts or DEFAULT_WORLD_COUNTS, on_row=write))
    print(f"wrote {json_path} and its .md table")
