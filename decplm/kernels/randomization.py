"""Per-world domain randomization (SPEC 5): every randomized quantity drawn within configured ranges for
the worlds that reset, and Gaussian action noise per step.

Streams are counter-based (see :mod:`decplm.kernels.rng`): a world's draws depend only on the seed, the step
counter at its reset and its index, so a run is reproducible from its seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import warp as wp

from decplm.errors import DecplmError
from decplm.kernels.commands import PHASE_PINCH
from decplm.kernels.rng import stream_for

# Nothing differentiates through these kernels: no adjoint code to generate and compile (a cold start compiles
# every module of the step).
wp.set_module_options({"enable_backward": False})


@dataclass(frozen=True)
class RandomizationConfig:
    """Ranges of the randomized quantities (uniform unless said otherwise)."""

    link_mass_scale_range: tuple[float, float] = (0.9, 1.1)
    """Factor [-] on each robot link's mass, drawn per link."""
    base_com_offset: tuple[float, float, float] = (0.02, 0.02, 0.01)
    """Half-range [m] per axis (x, y, z, base frame) of the base COM offset, drawn in ±half-range."""
    kp_scale_range: tuple[float, float] = (0.9, 1.1)
    """Factor [-] on the joint PD stiffness, per robot."""
    kd_scale_range: tuple[float, float] = (0.9, 1.1)
    """Factor [-] on the joint PD damping, per robot."""
    friction_range: tuple[float, float] = (0.6, 1.0)
    """Friction coefficient [-] of the pad–payload contact, per world."""
    payload_mass_range: tuple[float, float] = (0.1, 2.0)
    """Payload mass [kg], per world (phase 1 pins it at 100 kg: see :meth:`for_phase`)."""
    payload_force: float = 2.0
    """Half-range [N] per axis of the constant external force on the payload (world frame), from the lift start on
    (:func:`decplm.kernels.actuation.apply_external_wrenches`)."""
    payload_torque: float = 0.5
    """Half-range [N·m] per axis of the constant external torque on the payload (world frame), from the lift start on."""
    payload_wrench_weight_limits: tuple[float, float] = (0.1, 0.025)
    """Caps on the payload's disturbance relative to its weight ``m g``: the force's half-range is at most
    ``0.1 m g`` [N] and the torque's ``0.025 m g`` [N·m] (the drawn wrench is scaled down to fit,
    :func:`decplm.kernels.actuation.apply_external_wrenches`). At 2 kg the caps (1.96 N, 0.49 N·m) are about the
    absolute ranges above; a 0.2 kg box gets 0.2 N and 0.05 N·m. Without the caps, the ±2 N and ±0.5 N·m meant for
    the 2 kg box lift and tip phase 2's lightest payloads with no robot touching them: 16 of 101 zero-action
    episodes (32 worlds, 30 s) end with the box tipped within 1 s of their start, none with the caps."""
    base_force: float = 5.0
    """Half-range [N] per axis of the constant external force on each robot base (world frame)."""
    base_torque: float = 1.0
    """Half-range [N·m] per axis of the constant external torque on each robot base (world frame)."""
    initial_position_offset: float = 0.05
    """Range [m] of each robot's initial offset from its nominal start, in its heading frame: y in ±range, x (toward
    its contact frame) in [−range, 0], so no robot starts nearer its frame than its standoff. A robot started up to
    5 cm nearer pressed its pad into the payload at once: a log rolled away from it before the squeeze (3 of 8
    reference episodes, none with the x offset outward only)."""
    initial_yaw_offset: float = 0.1
    """Half-range [rad] of each robot's initial yaw offset from its nominal start."""
    start_clearance: float = 0.2
    """Least horizontal gap [m] between two robots' feet and knees that their start offsets may leave (the layout's
    own gap where that is smaller): a crowded pair starts at its nominal poses
    (:func:`decplm.kernels.resets.clear_crowded_start_offsets_kernel`). With 10 robots round the 2 kg box (0.46 m
    between bases) the offsets put neighbours' front calves on each other within 0.2 s in 3 of 8 worlds (the
    shipped team, seed 0), each such episode a robot failure; at the nominal poses none touched in the first 0.5 s,
    nor with this clearance, while 0.1 m still let 2 of the 8 touch by 0.5 s. Two robots stand farther apart than
    this and keep every offset; the larger the team, the more of its pairs start nominal."""
    action_noise_std: float = 0.02
    """Standard deviation [-] of the Gaussian noise added to every high-level action."""
    action_noise_correlation: float = 0.0
    """Correlation ``ρ`` [-] of the action noise from one control step to the next: an AR(1) process
    ``n ← ρ n + √(1 − ρ²) σ ε`` with the same stationary standard deviation ``σ`` (:attr:`action_noise_std`), drawn
    afresh at each episode's first step. 0 (the default) draws it independently every step. Each step's noise then
    jumps the arm's joint targets: with robots standing at a payload at rest the solver needs about 3-4× the
    iterations of steady targets, while a team that carries it needs about 5 % more (``decplm bench env``); at
    ρ = 0.9 the step-to-step change is 0.45 σ."""
    pinch_payload_mass: float = 100.0
    """Payload mass [kg] in phase 1, heavy so it does not move while robots learn to pinch."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.action_noise_correlation) and 0.0 <= self.action_noise_correlation < 1.0):
            raise DecplmError(f"action_noise_correlation must be in [0, 1), got {self.action_noise_correlation}")

    def for_phase(self, phase: int) -> RandomizationConfig:
        """This config with the phase's payload mass (phase 1: fixed ``pinch_payload_mass``)."""
        if phase == PHASE_PINCH:
            return replace(self, payload_mass_range=(self.pinch_payload_mass, self.pinch_payload_mass))
        return self


@wp.kernel
def sample_world_randomization_kernel(
    reset_mask: wp.array(dtype=wp.int32),
    seed: int,
    step_counter: wp.array(dtype=wp.int32),
    link_mass_scale_range: wp.vec2,
    base_com_offset: wp.vec3,
    kp_scale_range: wp.vec2,
    kd_scale_range: wp.vec2,
    friction_range: wp.vec2,
    payload_mass_range: wp.vec2,
    payload_wrench_limits: wp.vec2,
    base_wrench_limits: wp.vec2,
    initial_offset_limits: wp.vec2,
    payload_mass: wp.array(dtype=float),
    friction: wp.array(dtype=float),
    payload_force: wp.array(dtype=wp.vec3),
    payload_torque: wp.array(dtype=wp.vec3),
    link_mass_scale: wp.array3d(dtype=float),
    base_com: wp.array2d(dtype=wp.vec3),
    pd_gain_scale: wp.array2d(dtype=wp.vec2),
    base_force: wp.array2d(dtype=wp.vec3),
    base_torque: wp.array2d(dtype=wp.vec3),
    initial_pose_offset: wp.array2d(dtype=wp.vec3),
):
    world = wp.tid()
    if reset_mask[world] == 0:
        return
    # One stream per world, drawn in a fixed order: world quantities, then robot by robot.
    state = stream_for(seed, step_counter[0], world)
    payload_mass[world] = wp.randf(state, payload_mass_range[0], payload_mass_range[1])
    friction[world] = wp.randf(state, friction_range[0], friction_range[1])
    f = payload_wrench_limits[0]
    payload_force[world] = wp.vec3(wp.randf(state, -f, f), wp.randf(state, -f, f), wp.randf(state, -f, f))
    tau = payload_wrench_limits[1]
    payload_torque[world] = wp.vec3(wp.randf(state, -tau, tau), wp.randf(state, -tau, tau), wp.randf(state, -tau, tau))
    for robot in range(base_com.shape[1]):
        for link in range(link_mass_scale.shape[2]):
            link_mass_scale[world, robot, link] = wp.randf(state, link_mass_scale_range[0], link_mass_scale_range[1])
        c = base_com_offset
        base_com[world, robot] = wp.vec3(wp.randf(state, -c[0], c[0]), wp.randf(state, -c[1], c[1]), wp.randf(state, -c[2], c[2]))
        kp = wp.randf(state, kp_scale_range[0], kp_scale_range[1])
        kd = wp.randf(state, kd_scale_range[0], kd_scale_range[1])
        pd_gain_scale[world, robot] = wp.vec2(kp, kd)
        fb = base_wrench_limits[0]
        base_force[world, robot] = wp.vec3(wp.randf(state, -fb, fb), wp.randf(state, -fb, fb), wp.randf(state, -fb, fb))
        tb = base_wrench_limits[1]
        base_torque[world, robot] = wp.vec3(wp.randf(state, -tb, tb), wp.randf(state, -tb, tb), wp.randf(state, -tb, tb))
        p = initial_offset_limits[0]
        yaw = initial_offset_limits[1]
        # x toward the contact frame: never nearer than the standoff (initial_position_offset)
        initial_pose_offset[world, robot] = wp.vec3(wp.randf(state, -p, 0.0), wp.randf(state, -p, p), wp.randf(state, -yaw, yaw))


@wp.kernel
def add_action_noise_kernel(
    actions: wp.array3d(dtype=float),
    std: float,
    correlation: float,
    seed: int,
    step_counter: wp.array(dtype=wp.int32),
    episode_step: wp.array(dtype=wp.int32),
    noise: wp.array3d(dtype=float),
    noisy_actions: wp.array3d(dtype=float),
):
    world, robot = wp.tid()
    state = stream_for(seed, step_counter[0], world * actions.shape[1] + robot)
    fresh = episode_step[world] == 0 or correlation == 0.0  # independent draws need (and read) no state
    innovation = wp.sqrt(1.0 - correlation * correlation)
    for k in range(actions.shape[2]):
        draw = std * wp.randn(state)
        value = wp.where(fresh, draw, correlation * noise[world, robot, k] + innovation * draw)
        noise[world, robot, k] = value
        noisy_actions[world, robot, k] = actions[world, robot, k] + value


def sample_world_randomization(
    reset_mask: wp.array,
    seed: int,
    step_counter: wp.array,
    config: RandomizationConfig,
    payload_mass: wp.array,
    friction: wp.array,
    payload_force: wp.array,
    payload_torque: wp.array,
    link_mass_scale: wp.array,
    base_com: wp.array,
    pd_gain_scale: wp.array,
    base_force: wp.array,
    base_torque: wp.array,
    initial_pose_offset: wp.array,
) -> None:
    """Draws every randomized quantity for the worlds whose ``reset_mask`` is set (others untouched).

    Args:
        reset_mask: ``(world,)`` int32, 1 where a world starts a new episode.
        seed: run seed (use a different one from the observation noise's).
        step_counter: ``(1,)`` int32 global step index on the device (monotonic over the run).
        config: ranges (pass ``config.for_phase(phase)`` for the phase's payload mass).
        payload_mass: ``(world,)`` float output [kg].
        friction: ``(world,)`` float output, pad–payload friction coefficient [-].
        payload_force: ``(world,)`` vec3 output, external force on the payload [N, world frame].
        payload_torque: ``(world,)`` vec3 output, external torque on the payload [N·m, world frame].
        link_mass_scale: ``(world, robot, link)`` float output, factor on each link's mass [-].
        base_com: ``(world, robot)`` vec3 output, base COM offset [m, base frame].
        pd_gain_scale: ``(world, robot)`` vec2 output, (stiffness, damping) factors [-].
        base_force: ``(world, robot)`` vec3 output, external force on the base [N, world frame].
        base_torque: ``(world, robot)`` vec3 output, external torque on the base [N·m, world frame].
        initial_pose_offset: ``(world, robot)`` vec3 output, (dx [m], dy [m], dyaw [rad]) start offset.
    """
    wp.launch(
        sample_world_randomization_kernel,
        dim=payload_mass.shape[0],
        inputs=[
            reset_mask,
            seed,
            step_counter,
            wp.vec2(*config.link_mass_scale_range),
            wp.vec3(*config.base_com_offset),
            wp.vec2(*config.kp_scale_range),
            wp.vec2(*config.kd_scale_range),
            wp.vec2(*config.friction_range),
            wp.vec2(*config.payload_mass_range),
            wp.vec2(config.payload_force, config.payload_torque),
            wp.vec2(config.base_force, config.base_torque),
            wp.vec2(config.initial_position_offset, config.initial_yaw_offset),
        ],
        outputs=[
            payload_mass,
            friction,
            payload_force,
            payload_torque,
            link_mass_scale,
            base_com,
            pd_gain_scale,
            base_force,
            base_torque,
            initial_pose_offset,
        ],
        device=payload_mass.device,
    )


def add_action_noise(
    actions: wp.array, std: float, seed: int, step_counter: wp.array, noisy_actions: wp.array,
    correlation: float = 0.0, episode_step: wp.array | None = None, noise: wp.array | None = None,
) -> None:
    """Adds Gaussian noise of standard deviation ``std`` to every action, one stream per (step, world, robot); with a
    ``correlation`` ρ > 0 the noise is an AR(1) process across steps (:attr:`RandomizationConfig.action_noise_correlation`),
    restarted at each episode's first step.

    Args:
        actions: ``(world, robot, action)`` float high-level actions [-].
        std: noise standard deviation [-] (``RandomizationConfig.action_noise_std``).
        seed: run seed.
        step_counter: ``(1,)`` int32 global step index on the device.
        noisy_actions: ``(world, robot, action)`` float output.
        correlation: ρ in [0, 1).
        episode_step: ``(world,)`` int32 steps since each episode began (0: draw afresh); None: every step is fresh.
        noise: ``(world, robot, action)`` float the process's state, updated (None: a scratch array, for ρ = 0).
    """
    if correlation > 0.0 and (episode_step is None or noise is None):
        raise ValueError("correlated action noise needs the episode steps and the noise state it carries between steps")
    if episode_step is None:
        episode_step = wp.zeros(actions.shape[0], dtype=wp.int32, device=actions.device)
    if noise is None:
        noise = wp.zeros(actions.shape, dtype=float, device=actions.device)
    wp.launch(
        add_action_noise_kernel,
        dim=actions.shape[:2],
        inputs=[actions, float(std), float(correlation), seed, step_counter, episode_step],
        outputs=[noise, noisy_actions],
        device=noisy_actions.device,
    )
