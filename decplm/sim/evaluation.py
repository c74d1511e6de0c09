"""The paper's evaluation protocol for pinch-lift-move teams (SPEC 6), on :class:`decplm.sim.plm_env.PLMEnv`.

Protocol: 14 s episodes in phase 3 (pinch from 0 s, lift command from 3 s, move commands from 5 s); commands
``v_x, v_y, w_z ~ U[-0.4, 0.4]`` (m/s, rad/s) and ``h ~ U[0.1, 0.3]`` m, never zeroed
(:meth:`CommandSampling.evaluation`); dynamics randomization (disturbance wrenches, link masses, gains, pad
friction, action noise) and observation noise on; robots start near their frames with small random offsets
(±5 cm, ±0.1 rad); the payload has the evaluated mass in every world. Any team size 2..10, any payload (the 4
built-in kinds, a payload USD from anywhere, or an authored scene).

Episodes run in rounds of ``world_count`` worlds that all start together; a world's episode ends at its first
termination (drop, fall, unstable state) or at the episode length, and what the world does after that (the
environment resets it by itself) is ignored. Per step the host reads the few per-world buffers the metrics need
(:class:`decplm.evaluation_metrics.EpisodeTraces`); the metrics and their time windows are defined in
:mod:`decplm.evaluation_metrics`.

Robot-robot collisions are detected from the physics contacts (Newton's ``Contacts`` after each control step,
i.e. the last substep's contact set, which includes pairs within the 1 cm detection gap): any contact between
shapes of two different robots of a world marks both robots.

A policy is anything that writes ``env.actions`` ``(world, robot, 9)`` from ``env.observations["policy"]``
``(world, robot, 66)`` (:class:`Policy`): a trained actor run by Warp kernels (:class:`MLPPolicy`), the scripted
pinch-lift controller (:class:`ScriptedPolicy`), or one ONNX session per robot
(:class:`decplm.sim.decentralized.DecentralizedOnnxPolicy`).
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from decplm import evaluation_metrics as metrics
from decplm.errors import CheckpointMismatchError, DecplmError
from decplm.kernels.commands import CommandSampling
from decplm.kernels.observations import ACTOR_OBSERVATION_SIZE, CONTACT_FRAME_HOLDS, actor_observation_layout
from decplm.overrides import json_option
from decplm.sim.plm_env import ACTION_SIZE, ARM_REFERENCE_FIELDS, LowLevelController, PLMEnv, PLMEnvConfig
from decplm.usd.scene import MAX_ROBOTS, read_scene

MIN_ROBOTS = 2
"""Smallest evaluated team (one robot cannot pinch)."""
BUILT_IN_PAYLOADS = ("box", "log", "barrel", "couch")


@dataclass(frozen=True)
class EvaluationConfig:
    """One evaluated configuration: payload, team, mass, episodes, device."""

    payload: str = "box"
    """A built-in payload (box, log, barrel, couch), a payload USD file, a mesh file (OBJ, STL, PLY, OFF, glTF / GLB,
    in metres, z up: :mod:`decplm.usd.mesh_payload`; it needs ``mass``), or a scene USD file."""
    robot_count: int | None = 2
    """Team size N (2..10); None takes a scene file's own (required for payloads)."""
    mass: float | None = None
    """Payload mass [kg]; None keeps the payload's (or scene's) own."""
    episodes: int = 500
    """Episodes to evaluate (the paper: 500 per configuration)."""
    world_count: int | None = None
    """Worlds simulated together; None: ``min(episodes, 500)`` on CUDA, ``min(episodes, 4)`` on the CPU."""
    seed: int = 0
    """Seed of every random stream (commands, noise, randomization, start offsets)."""
    device: str | None = None
    """Warp device; default: the GPU when present."""
    episode_length: float = 14.0
    """Episode length [s]; the protocol's is 14 s (shorter only for quick checks: the windows are clipped)."""
    windows: metrics.MetricWindows = field(default_factory=metrics.MetricWindows)
    """Metric time windows and the lift tolerance."""
    randomize: bool = True
    """Dynamics randomization and start offsets (the protocol: on)."""
    observation_noise: bool = True
    """Observation noise on the actor's inputs (the protocol: on)."""
    detect_robot_contacts: bool = True
    """Count robot-robot collisions as failures: the env's robot contact sensor (a contact force above
    ``PLMEnvConfig.robot_collision_threshold``, 1 N, between bodies of two different robots of a world)."""
    contact_height: float | None = None
    """Pad height above the ground [m] for a built-in or payload-file scene (:attr:`decplm.usd.scene.SceneConfig.contact_height`;
    None: the payload's mid-height); a scene file brings its own contact frames."""
    low_level_policy: str | None = None
    """Checkpoint of the frozen low-level locomotion policy run inside the step; None holds the stance."""
    contact_frame_mode: str = "cf+"
    """``cf+`` (``bT_cf`` shown all episode at 50 Hz) or ``cf_init`` (shown for 2 s from the first step, masked
    after: the deployment mode of cf_init policies)."""
    contact_frame_hold: str = "base"
    """What the shown frame keeps between refreshes, as the policy was trained
    (:attr:`decplm.kernels.observations.ObservationConfig.contact_frame_hold`): ``base``, ``odometry`` or ``lift``."""
    arm_lift_reference: float = 0.0
    """The lift reference the policy was trained with (:attr:`decplm.sim.plm_env.PLMEnvConfig.arm_lift_reference`;
    0: none): part of what its actions mean, so an evaluation must use the training run's value."""
    arm_squeeze_reference: float = 0.0
    """The squeeze reference it was trained with (:attr:`decplm.sim.plm_env.PLMEnvConfig.arm_squeeze_reference`)."""
    arm_squeeze_ramp: float = 1.0
    """The squeeze reference's ramp it was trained with (:attr:`decplm.sim.plm_env.PLMEnvConfig.arm_squeeze_ramp`)."""
    arm_reference_ik: bool = False
    """Whether it was trained on the IK arm reference (:attr:`decplm.sim.plm_env.PLMEnvConfig.arm_reference_ik`)."""
    arm_reference_base_hold_gain: float = PLMEnvConfig.arm_reference_base_hold_gain
    """The IK reference's base hold it was trained with [1/s] (:attr:`decplm.sim.plm_env.PLMEnvConfig.arm_reference_base_hold_gain`)."""
    arm_reference_feedforward: float = PLMEnvConfig.arm_reference_feedforward
    """The IK reference's carry feed-forward it was trained with (:attr:`decplm.sim.plm_env.PLMEnvConfig.arm_reference_feedforward`)."""
    arm_reference_tangential_hold_gain: float = PLMEnvConfig.arm_reference_tangential_hold_gain
    """The IK reference's base hold along the payload's face it was trained with [1/s]
    (:attr:`decplm.sim.plm_env.PLMEnvConfig.arm_reference_tangential_hold_gain`)."""
    arm_reference_grip_gain: float = PLMEnvConfig.arm_reference_grip_gain
    """The IK reference's grip loop it was trained with [m/(N s)] (:attr:`decplm.sim.plm_env.PLMEnvConfig.arm_reference_grip_gain`; 0: off)."""
    arm_reference_grip_margin: float = PLMEnvConfig.arm_reference_grip_margin
    """The grip loop's normal force per newton of tangential load (:attr:`decplm.sim.plm_env.PLMEnvConfig.arm_reference_grip_margin`)."""
    arm_reference_grip_floor: float = PLMEnvConfig.arm_reference_grip_floor
    """The grip loop's least normal force [N] (:attr:`decplm.sim.plm_env.PLMEnvConfig.arm_reference_grip_floor`)."""
    robot_loss_time: float | None = None
    """Episode time [s] at which one robot, drawn per episode from the seed, lets go and stands still
    (:attr:`decplm.sim.plm_env.PLMEnvConfig.robot_loss_time`); the others, told nothing, carry on. Its fall and its
    contacts are no robot failure; the payload's drops count. None: no robot is lost (the protocol)."""
    solver: dict[str, Any] | None = None
    """:class:`~decplm.sim.scene.SolverConfig` fields to change for this evaluation, e.g. ``{"impratio": 100.0}``
    (an A/B of a solver setting on a trained team; recorded in the report). None: the defaults, as training uses."""

    def __post_init__(self) -> None:
        if self.robot_count is not None and not MIN_ROBOTS <= self.robot_count <= MAX_ROBOTS:
            raise DecplmError(f"team size must be between {MIN_ROBOTS} and {MAX_ROBOTS} robots, got {self.robot_count}")
        if self.mass is not None and not (self.mass > 0 and math.isfinite(self.mass)):
            raise DecplmError(f"payload mass must be a positive number of kilograms, got {self.mass}")
        if self.episodes < 1:
            raise DecplmError(f"episodes must be at least 1, got {self.episodes}")
        if self.world_count is not None and self.world_count < 1:
            raise DecplmError(f"world count must be at least 1, got {self.world_count}")
        if not self.episode_length > 0:
            raise DecplmError(f"episode length must be positive, got {self.episode_length}")
        if self.robot_loss_time is not None:
            check_robot_loss_time(self.robot_loss_time, self.episode_length, self.robot_count)
        if self.contact_frame_mode not in ("cf+", "cf_init"):
            raise DecplmError(f"contact-frame mode must be cf+ or cf_init, got {self.contact_frame_mode!r}")
        if self.contact_frame_hold not in CONTACT_FRAME_HOLDS:
            raise DecplmError(f"contact-frame hold must be one of {', '.join(CONTACT_FRAME_HOLDS)}, got {self.contact_frame_hold!r}")


def check_robot_loss_time(seconds: float, episode_length: float, robot_count: int | None) -> None:
    """Refuse a robot loss time that is not a time inside the episode, or a loss from a team of one.

    Raises:
        DecplmError: ``seconds`` is NaN, negative or not before ``episode_length`` [s], or ``robot_count`` is below 2.
    """
    if not (math.isfinite(seconds) and 0.0 <= seconds < episode_length):
        raise DecplmError(f"robot loss time must be a time in the {episode_length:g} s episode (0 <= t < {episode_length:g} s), got {seconds}")
    if robot_count is not None and robot_count < MIN_ROBOTS:
        raise DecplmError(f"losing a robot needs a team of at least {MIN_ROBOTS} robots, got {robot_count}")


def reference_gains(policy: str, hold_gain: float | None, feedforward: float | None, tangential: float | None = None) -> dict:
    """The IK reference's base hold, carry feed-forward and hold along the face ``--reference-hold-gain`` /
    ``--reference-feedforward`` / ``--reference-tangential-hold-gain`` ask for (None: as shipped), as
    :class:`EvaluationConfig` fields; only for ``policy`` ``reference``: a trained policy keeps the values it was
    trained with (they are part of what its actions mean).

    Raises:
        DecplmError: a gain is given for another policy, or is not a finite number >= 0.
    """
    flags = {"arm_reference_base_hold_gain": ("--reference-hold-gain", hold_gain),
             "arm_reference_feedforward": ("--reference-feedforward", feedforward),
             "arm_reference_tangential_hold_gain": ("--reference-tangential-hold-gain", tangential)}
    gains = {name: value for name, (_, value) in flags.items() if value is not None}
    if gains and policy != "reference":
        raise DecplmError(
            "--reference-hold-gain, --reference-feedforward and --reference-tangential-hold-gain set the reference's gains "
            "(--policy reference); a trained policy is evaluated with the gains it was trained with"
        )
    for name, value in gains.items():
        if not (math.isfinite(value) and value >= 0):
            raise DecplmError(f"{flags[name][0]} must be a finite number >= 0, got {value}")
    return gains


def arm_reference_overrides(text: str | None) -> dict:
    """``--arm-reference``'s JSON: arm-reference fields (:data:`decplm.sim.plm_env.ARM_REFERENCE_FIELDS`) to change
    for this evaluation, whatever the policy was trained with, e.g. ``{"arm_squeeze_reference": 0.03}``: an A/B of a
    reference setting on a trained team (the report's ``arm_reference`` shows the values run). ``{}`` for None or empty.

    Raises:
        DecplmError: ``text`` is not JSON, names another field, or gives a field a value of another type (a number;
            true or false for ``arm_reference_ik``).
    """
    data = json_option(text, "--arm-reference", "arm-reference fields", ARM_REFERENCE_FIELDS)
    out = {}
    for name, value in data.items():
        flag = isinstance(PLMEnvConfig.__dataclass_fields__[name].default, bool)
        if isinstance(value, bool) != flag or not isinstance(value, (int, float)):
            raise DecplmError(f"--arm-reference {name} must be {'true or false' if flag else 'a number'}, got {value!r}")
        out[name] = value if flag else float(value)
    return out


# ----------------------------------------------------------------------------------------------------
# policies
# ----------------------------------------------------------------------------------------------------


class Policy(Protocol):
    """Maps the env's ``(world, robot, 66)`` policy observations to its ``(world, robot, 9)`` actions."""

    name: str
    """What the results call it (``scripted``, a checkpoint path, ...)."""

    def bind(self, env: PLMEnv) -> None:
        """Called once with the environment it will drive (allocate per-batch buffers here)."""

    def reset(self, env: PLMEnv) -> None:
        """Called after every round's reset (all worlds start new episodes)."""

    def act(self, env: PLMEnv) -> None:
        """Write ``env.actions`` from the current state / observations."""


class ScriptedPolicy:
    """The scripted pinch-lift controller (:class:`decplm.sim.scripted.ScriptedPinchLift`): IK on the host, a
    pinch and a 15 cm lift, zero base commands. It ignores the move commands, so its velocity errors show what
    standing still scores."""

    name = "scripted"

    def __init__(self) -> None:
        self.controller = None

    def bind(self, env: PLMEnv) -> None:
        self.reset(env)

    def reset(self, env: PLMEnv) -> None:
        from decplm.sim.scripted import ScriptedPinchLift

        self.controller = ScriptedPinchLift(env)

    def act(self, env: PLMEnv) -> None:
        env.actions.assign(self.controller.actions())


REFERENCE_SQUEEZE = 0.06
"""Squeeze [m] of :class:`ReferencePolicy`'s IK reference: the one phase 2 trains on
(``configs/high_level/train.json``, ``arm_squeeze_reference``)."""


class ReferencePolicy:
    """The zero action on the IK arm reference (:attr:`decplm.sim.plm_env.PLMEnvConfig.arm_reference_ik` with a
    :data:`REFERENCE_SQUEEZE` squeeze): no network, every robot reaching, squeezing, lifting and holding from its
    own shown frame and command alone. What a policy trained on that reference starts from; it stands while the
    payload is commanded to move (``arm_ik.BASE_FEEDFORWARD`` is off), so its velocity errors are standing still's.
    Its evaluation needs the reference on (``decplm eval plm --policy reference`` sets it)."""

    name = "reference"

    def bind(self, env: PLMEnv) -> None:
        if not env.config.arm_reference_ik:
            raise DecplmError("the reference policy needs an environment with arm_reference_ik on")

    def reset(self, env: PLMEnv) -> None:
        pass

    def act(self, env: PLMEnv) -> None:
        env.actions.zero_()


def check_actor_layout(checkpoint: Mapping[str, Any], label: str = "policy") -> None:
    """Raise :class:`CheckpointMismatchError` unless a checkpoint's actor reads this env's 66 policy observations
    and writes 9 actions (the critic, which depends on the team size, is not checked: any N may run it)."""
    expected = [(f.name, f.size) for f in actor_observation_layout()]
    layout = checkpoint.get("observation_layout", {}) if isinstance(checkpoint, Mapping) else {}
    saved = [(str(n), int(s)) for n, s in layout.get("policy", [])]
    problems = []
    for index in range(max(len(saved), len(expected))):
        a = saved[index] if index < len(saved) else None
        b = expected[index] if index < len(expected) else None
        if a != b:
            describe = lambda t: "nothing" if t is None else f"'{t[0]}' ({t[1]})"
            problems.append(f"policy term {index}: checkpoint has {describe(a)}, the PLM environment has {describe(b)}")
    if checkpoint.get("action_size") != ACTION_SIZE:
        problems.append(f"action size: checkpoint has {checkpoint.get('action_size')}, the PLM environment has {ACTION_SIZE}")
    if problems:
        raise CheckpointMismatchError(f"{label} is not a pinch-lift-move policy: " + "; ".join(problems[:3]) + ("; ..." if len(problems) > 3 else ""))


class MLPPolicy:
    """A trained actor (normalizer + MLP) run by Warp kernels on the env's device, all robots in one launch.

    Args:
        weights: the actor's parameters (:func:`decplm.sim.policy_weights.mlp_weights_from_state_dict`).
        name: what results call it (e.g. the checkpoint path).
    """

    def __init__(self, weights, name: str = "mlp"):
        if weights.input_size != ACTOR_OBSERVATION_SIZE or weights.output_size != ACTION_SIZE:
            raise CheckpointMismatchError(
                f"{name}: actor maps {weights.input_size} -> {weights.output_size}, the PLM environment needs "
                f"{ACTOR_OBSERVATION_SIZE} -> {ACTION_SIZE}"
            )
        self.weights = weights
        self.name = name
        self.network = None

    @classmethod
    def from_checkpoint(cls, checkpoint: Mapping[str, Any], name: str = "checkpoint") -> MLPPolicy:
        """The actor of a training checkpoint dict (as :func:`decplm.train.checkpoint.load_checkpoint` returns),
        after checking its observation layout and action size."""
        from decplm.sim.policy_weights import mlp_weights_from_state_dict

        check_actor_layout(checkpoint, name)
        activation = checkpoint.get("config", {}).get("model", {}).get("activation", "elu")
        return cls(mlp_weights_from_state_dict(checkpoint["model"], activation=activation), name)

    def bind(self, env: PLMEnv) -> None:
        from decplm.sim.policy_weights import FrozenMLP

        self.network = FrozenMLP(self.weights, env.world_count, env.robot_count, env.device)

    def reset(self, env: PLMEnv) -> None:
        return None

    def act(self, env: PLMEnv) -> None:
        self.network.evaluate(env.observations["policy"], env.actions)


def centralized_team_size(checkpoint: Mapping[str, Any]) -> int | None:
    """The team size a ``--baseline centralized`` checkpoint acts for (its policy group holds that many robots'
    observations), or None for a checkpoint of a shared per-robot actor, which any team size runs."""
    if checkpoint.get("plm", {}).get("baseline") != "centralized":
        return None
    return len(checkpoint.get("observation_layout", {}).get("policy", [])) // len(actor_observation_layout())


class CentralizedPolicy(MLPPolicy):
    """The centralized baseline's trained policy: one network for a team of exactly ``team_size`` robots, reading
    their policy observations side by side (robot 0's first) and writing their actions side by side, as
    :class:`decplm.train.plm.CentralizedTeamEnv` trained it.

    Args:
        weights: the network's parameters (``team_size × 66`` inputs, ``team_size × 9`` outputs).
        team_size: robots it acts for.
        name: what results call it.
    """

    def __init__(self, weights, team_size: int, name: str = "centralized"):
        if weights.input_size != team_size * ACTOR_OBSERVATION_SIZE or weights.output_size != team_size * ACTION_SIZE:
            raise CheckpointMismatchError(
                f"{name}: the centralized network maps {weights.input_size} -> {weights.output_size}, a team of "
                f"{team_size} needs {team_size * ACTOR_OBSERVATION_SIZE} -> {team_size * ACTION_SIZE}"
            )
        self.weights, self.team_size, self.name = weights, team_size, name
        self.network = None

    @classmethod
    def from_checkpoint(cls, checkpoint: Mapping[str, Any], name: str = "checkpoint") -> CentralizedPolicy:
        """The network of a ``--baseline centralized`` training checkpoint."""
        from decplm.sim.policy_weights import mlp_weights_from_state_dict

        team_size = centralized_team_size(checkpoint)
        activation = checkpoint.get("config", {}).get("model", {}).get("activation", "elu")
        return cls(mlp_weights_from_state_dict(checkpoint["model"], activation=activation), team_size, name)

    def bind(self, env: PLMEnv) -> None:
        from decplm.sim.policy_weights import FrozenMLP

        if env.robot_count != self.team_size:
            raise DecplmError(f"{self.name} is a centralized policy for {self.team_size} robots; this scene has "
                              f"{env.robot_count}")
        W, R = env.world_count, env.robot_count
        self.network = FrozenMLP(self.weights, W, 1, env.device)
        # Views of the env's (world, robot, ...) buffers as one joint row a world: no copies.
        self._joint_observations = env.observations["policy"].reshape((W, 1, R * ACTOR_OBSERVATION_SIZE))
        self._joint_actions = env.actions.reshape((W, 1, R * ACTION_SIZE))

    def act(self, env: PLMEnv) -> None:
        self.network.evaluate(self._joint_observations, self._joint_actions)


# ----------------------------------------------------------------------------------------------------
# scenes
# ----------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ResolvedScene:
    """The scene file an evaluation runs and what it holds."""

    path: Path
    """Scene USD (authored into a temporary folder unless one was given)."""
    payload: str
    """Payload label for results: the kind, or the file's name."""
    robot_count: int
    mass: float
    """Evaluated payload mass [kg]."""


def is_scene_file(path: str | Path) -> bool:
    """Whether a USD file is a decplm scene (``/World`` with ``decplm:robotCount``), not a bare payload.

    Raises:
        UsdFormatError: the file does not exist or is not readable as USD.
    """
    from decplm.usd.stage import open_stage

    stage = open_stage(path, "payload or scene file")
    world = stage.GetPrimAtPath("/World")
    return bool(world) and bool(world.GetAttribute("decplm:robotCount"))


def resolve_scene(config: EvaluationConfig, work_dir: str | Path | None = None) -> ResolvedScene:
    """The scene of an evaluation: an authored scene as given, or one authored for a payload kind or file.

    Raises:
        DecplmError: unknown payload, a team size that does not fit, a scene whose team size differs from
            ``robot_count``.
        UsdFormatError: an unreadable USD file or one that is neither a scene nor a payload rigid body.
    """
    from decplm.usd.mesh_payload import is_mesh_file
    from decplm.usd.scene import PAYLOAD_FILE_SUFFIXES, USD_SUFFIXES, SceneConfig, read_scene, write_scene_usd

    payload = config.payload
    if payload not in BUILT_IN_PAYLOADS and not is_mesh_file(payload):  # a mesh is a payload, never a scene
        path = Path(payload)
        if path.suffix.lower() not in USD_SUFFIXES:
            raise DecplmError(
                f"unknown payload {payload!r}; choose one of {', '.join(BUILT_IN_PAYLOADS)} or give a payload or scene "
                f"file ({', '.join(PAYLOAD_FILE_SUFFIXES)})"
            )
        if is_scene_file(path):
            description = read_scene(path)
            if config.robot_count is not None and config.robot_count != description.robot_count:
                raise DecplmError(f"scene {path} has {description.robot_count} robots, {config.robot_count} were asked for")
            if not MIN_ROBOTS <= description.robot_count <= MAX_ROBOTS:
                raise DecplmError(f"team size must be between {MIN_ROBOTS} and {MAX_ROBOTS} robots, scene {path} has {description.robot_count}")
            if config.contact_height is not None:
                raise DecplmError(f"scene {path} brings its own contact frames; a contact height applies to a payload only")
            mass = config.mass if config.mass is not None else description.payload_mass
            return ResolvedScene(path, path.name, description.robot_count, float(mass))
    if config.robot_count is None:
        raise DecplmError("give the team size (robots) for a payload; only a scene file fixes its own")
    work_dir = Path(work_dir) if work_dir is not None else Path(tempfile.mkdtemp(prefix="decplm-eval-"))
    stem = Path(payload).stem if payload not in BUILT_IN_PAYLOADS else payload
    scene_path = work_dir / f"scene_{stem}_{config.robot_count}r.usda"
    write_scene_usd(scene_path, SceneConfig(payload=payload, robot_count=config.robot_count, mass=config.mass, contact_height=config.contact_height))
    description = read_scene(scene_path)
    label = payload if payload in BUILT_IN_PAYLOADS else Path(payload).name
    return ResolvedScene(scene_path, label, config.robot_count, float(description.payload_mass))


def _default_world_count(config: EvaluationConfig, device: str) -> int:
    if config.world_count is not None:
        return min(config.world_count, config.episodes)
    return min(config.episodes, 500 if str(device).startswith("cuda") else 4)


# ----------------------------------------------------------------------------------------------------
# the evaluation loop
# ----------------------------------------------------------------------------------------------------


@dataclass
class EvaluationResult:
    """What one evaluated configuration gives."""

    summary: dict
    """:func:`decplm.evaluation_metrics.summarize` plus ``robots``, ``payload``, ``mass``, ``seed``, ``device``,
    ``episode_length``, ``world_count``, ``policy`` and ``low_level`` (the frozen low-level policy's provenance:
    source file, sha256, commit, iteration; None for the stand-in that holds the stance), and with a robot loss
    (:attr:`EvaluationConfig.robot_loss_time`) ``robot_loss``: its ``time`` [s], ``lost_episodes`` (episodes still
    running at that time), ``lost_per_robot`` (of those, how many lost each robot index) and ``lost_robot`` (each
    episode's lost robot, −1 where it ended before the loss)."""
    traces: metrics.EpisodeTraces
    """Every episode's recorded samples."""
    replay_body_q: np.ndarray | None = None
    """``(T, bodies_per_world, 7)`` body poses (position, quaternion xyzw) of world 0's first episode from its
    start (t = 0) while it ran, one per control step, when asked for."""
    replay_time: np.ndarray | None = None
    """``(T,)`` episode time [s] of each replay sample (0 for the first, then one control step apart)."""
    replay_command: np.ndarray | None = None
    """``(T, 4)`` the active command (v_x [m/s], v_y [m/s], w_z [rad/s], h [m]) at each replay sample."""
    replay_target_pose: np.ndarray | None = None
    """``(T, 7)`` the target payload pose (position [m], quaternion xyzw) at each replay sample."""
    replay_pad_position: np.ndarray | None = None
    """``(T, robot, 3)`` each pad's contact point [m] at each replay sample."""
    replay_pad_force: np.ndarray | None = None
    """``(T, robot)`` each pad's normal force on the payload [N] at each replay sample (0 at t = 0)."""
    control_dt: float = 0.02
    """Seconds between samples [s]."""
    env: PLMEnv | None = None
    """The environment that ran (its model and scene describe the replay's bodies and shapes)."""


def make_evaluation_env(
    scene: ResolvedScene, config: EvaluationConfig, low_level: LowLevelController | None = None, world_count: int | None = None,
) -> PLMEnv:
    """The phase-3 environment of the protocol for ``scene`` (commands, randomization and noise as SPEC 6), with
    ``world_count`` worlds (default: ``config``'s, :attr:`EvaluationConfig.world_count`)."""
    from decplm.kernels.observations import ObservationConfig
    from decplm.sim.scene import SolverConfig, default_device

    device = config.device or default_device()
    world_count = world_count or _default_world_count(config, device)
    cf_init = config.contact_frame_mode == "cf_init"
    env_config = PLMEnvConfig(
        world_count=world_count,
        device=device,
        seed=config.seed,
        phase=3,
        sampling=CommandSampling.evaluation(),
        randomize=config.randomize,
        observation_noise=config.observation_noise,
        observation=ObservationConfig(cf_init=cf_init, contact_frame_update_rate=0.0 if cf_init else 50.0,
                                      contact_frame_hold=config.contact_frame_hold),
        detect_robot_collisions=config.detect_robot_contacts,
        measure_robot_gaps=config.detect_robot_contacts,
        robot_loss_time=config.robot_loss_time,
        **({"solver": replace(SolverConfig(), **config.solver)} if config.solver else {}),
        **{name: getattr(config, name) for name in ARM_REFERENCE_FIELDS},
    )
    if low_level is None and config.low_level_policy:
        from decplm.sim.low_level import FrozenLocomotionController

        robots = config.robot_count or read_scene(scene.path).robot_count
        low_level = FrozenLocomotionController.from_checkpoint(config.low_level_policy, world_count, robots, device)
    return PLMEnv(scene.path, env_config, low_level=low_level)


def solver_changes(solver) -> dict[str, Any]:
    """The fields of a :class:`~decplm.sim.scene.SolverConfig` that differ from its defaults."""
    from dataclasses import fields

    from decplm.sim.scene import SolverConfig

    default = SolverConfig()
    return {f.name: getattr(solver, f.name) for f in fields(solver) if getattr(solver, f.name) != getattr(default, f.name)}


def _device_label(env: PLMEnv) -> str:
    return "cpu" if env.device.is_cpu else str(env.device.name)


def evaluate_plm(
    config: EvaluationConfig,
    policy: Policy,
    *,
    low_level: LowLevelController | None = None,
    record_replay: bool = False,
    progress: Callable[[int], None] | None = None,
    work_dir: str | Path | None = None,
    env: PLMEnv | None = None,
    scene: ResolvedScene | None = None,
) -> EvaluationResult:
    """Evaluate ``policy`` on one configuration with the paper's protocol.

    Args:
        config: payload, team, mass, episodes, seed, device.
        policy: writes the actions (see :class:`Policy`).
        low_level: the low-level controller inside the env's step (default: the env's stand-in, legs hold).
        record_replay: keep world 0's body poses of the first episode (for :mod:`decplm.sim.replay`).
        progress: called with the number of control steps done since the last call (a progress bar's update).
        work_dir: where scenes authored for payloads are written (default: a temporary folder).
        env: an environment made by :func:`make_evaluation_env` to reuse (``scene`` must then be given too).
        scene: the resolved scene of ``env``.

    Returns:
        The summary (SPEC 7 keys and counts), all traces, and the replay poses when asked for.
    """
    if env is None:
        scene = resolve_scene(config, work_dir)
        env = make_evaluation_env(scene, config, low_level)
    elif scene is None:
        raise DecplmError("evaluate_plm: an env given without its scene")
    return _evaluate(env, scene, config, policy, [scene.mass], record_replay, progress)[0]


@dataclass(frozen=True)
class WorldBlock:
    """One configuration of :func:`evaluate_plm_together`: what a block of worlds changes from the shared config,
    the things one world can have apart from its neighbours."""

    mass: float | None = None
    """Payload mass [kg]; None: the config's (:attr:`EvaluationConfig.mass`, else the payload's own)."""
    robot_loss_time: float | None = None
    """Episode time [s] at which each episode loses a robot (:attr:`EvaluationConfig.robot_loss_time`); None: none."""


def evaluate_plm_together(
    config: EvaluationConfig,
    blocks: Sequence[WorldBlock],
    policy: Policy,
    *,
    low_level: LowLevelController | None = None,
    progress: Callable[[int], None] | None = None,
    work_dir: str | Path | None = None,
) -> list[EvaluationResult]:
    """Evaluate ``policy`` on one payload and team in several configurations together, in one environment.

    Each block is a configuration of its own (``config.episodes`` episodes, its own summary) simulated in worlds of
    its own: ``config``'s world count (:attr:`EvaluationConfig.world_count`) times ``len(blocks)`` worlds step
    together, the ``i``-th run of them holding ``blocks[i]``'s payload mass and robot loss. The worlds never interact
    and every random draw is keyed by its world index, so the first block's episodes are those of
    :func:`evaluate_plm` in that configuration (to float rounding); the other blocks draw other commands and
    randomization, as a run with other worlds would. A mass sweep then takes one scene, one build and one captured
    step, and the device runs its worlds side by side instead of one small batch after another. Blocks that ask for
    the same configuration (the payload's own mass given as a number, say) share one block of worlds and its result.
    ``config.robot_loss_time`` is unused: each block says its own.

    Returns:
        One :class:`EvaluationResult` per block, in order (all with the same ``env``).

    Raises:
        DecplmError: no blocks, a mass that is not a positive number of kilograms, or a loss time outside the episode.
    """
    if not blocks:
        raise DecplmError("evaluate_plm_together needs at least one configuration (block of worlds)")
    for block in blocks:  # each block as a configuration of its own: the config's checks say what is wrong
        replace(config, mass=config.mass if block.mass is None else block.mass, robot_loss_time=block.robot_loss_time)
    from decplm.sim.scene import default_device

    first_loss = next((b.robot_loss_time for b in blocks if b.robot_loss_time is not None), None)
    config = replace(config, robot_loss_time=first_loss)
    scene = resolve_scene(config, work_dir)
    # One block per distinct configuration: the team sweep's payload at its own mass is also the mass sweep's point.
    wanted = [(scene.mass if b.mass is None else float(b.mass), b.robot_loss_time) for b in blocks]
    distinct = list(dict.fromkeys(wanted))
    size = _default_world_count(config, config.device or default_device())
    env = make_evaluation_env(scene, config, low_level, world_count=size * len(distinct))
    if first_loss is not None:
        env.set_robot_loss_times(np.repeat([math.nan if t is None else t for _, t in distinct], size))
    results = _evaluate(env, scene, config, policy, [m for m, _ in distinct], False, progress, [t is not None for _, t in distinct])
    return [replace(results[distinct.index(key)], summary=dict(results[distinct.index(key)].summary)) for key in wanted]


def _evaluate(
    env: PLMEnv,
    scene: ResolvedScene,
    config: EvaluationConfig,
    policy: Policy,
    masses: list[float],
    record_replay: bool,
    progress: Callable[[int], None] | None,
    losing_blocks: list[bool] | None = None,
) -> list[EvaluationResult]:
    """The protocol's rounds on ``env``, whose worlds are ``len(masses)`` equal blocks, block ``i`` at ``masses[i]``
    (and losing a robot where ``losing_blocks[i]``, default: wherever the env loses one): one result per block, each
    of ``config.episodes`` episodes; the replay is world 0's."""
    W, R = env.world_count, env.robot_count
    if W % len(masses):
        raise DecplmError(f"{W} worlds do not split into {len(masses)} equal blocks of payload masses")
    block = W // len(masses)
    world_mass = np.repeat(np.asarray(masses, dtype=np.float64), block)
    dt = env.config.control_dt
    steps = int(round(min(config.episode_length, env.config.episode_length) / dt))
    rounds = math.ceil(config.episodes / block)
    policy.bind(env)
    bodies_per_world = env.model.body_count // W
    parts: list[list[metrics.EpisodeTraces]] = [[] for _ in masses]  # per block, per round
    losing = env.config.robot_loss_time is not None
    lost_parts: list[list[np.ndarray]] = [[] for _ in masses]  # per block, per round: the robot lost, -1 where none
    replay: dict[str, list[np.ndarray]] = {name: [] for name in _REPLAY_FIELDS}
    time = np.arange(1, steps + 1) * dt
    lift_start = env.config.timeline.lift_start_time - 1e-6
    for round_index in range(rounds):
        env.reset()
        if config.randomize:
            env.randomize_model()  # pad friction of the new draw
        env.set_payload_mass(world_mass)
        policy.reset(env)
        take = min(block, config.episodes - round_index * block)
        trace = _allocate(W, steps, R)
        trace.rest_height[:] = env.payload_rest_height.numpy()
        pad_start = np.full((W, R, 3), np.nan)
        ended = np.zeros(W, dtype=bool)
        chosen = env.lost_robot.numpy().copy()
        lost = np.zeros(W, dtype=bool)
        if record_replay and round_index == 0:
            _record_replay_sample(env, bodies_per_world, replay, sensed=False)  # t = 0
        for k in range(steps):
            policy.act(env)
            env.step()
            terminated = env.terminated.numpy().astype(bool)
            truncated = env.truncated.numpy().astype(bool)
            unstable = env.unstable.numpy().astype(bool)
            running = ~ended
            # Flags of the step a world ends on are its final ones; its state is already the next episode's.
            trace.payload_dropped |= running & env.payload_dropped.numpy().astype(bool)
            trace.robot_fallen |= running[:, None] & env.robot_fallen.numpy().astype(bool)
            trace.unstable |= running & unstable
            finishing = terminated | truncated | unstable
            if losing:  # the step's flags, also where it ends (a reset draws the next robot, keeps the flags)
                lost |= running & env.robot_lost.numpy().astype(bool).any(axis=1)
            alive = running & ~finishing
            trace.alive[:, k] = alive
            if config.detect_robot_contacts:
                # A collision is a world's event: every robot of that world is marked.
                touching = running & env.robot_collision.numpy().astype(bool)
                first_touch = touching & np.isnan(trace.robot_contact_time)
                trace.robot_contact |= touching[:, None]
                trace.robot_contact_time[first_touch] = time[k]
                if env.measures_robot_gaps:
                    gaps = env.robot_gap.numpy()  # (world, robot): each robot's least distance to another's legs
                    trace.least_robot_gap[running] = np.fmin(trace.least_robot_gap[running], gaps.min(axis=1)[running])
                    trace.robot_contact_pair[first_touch] = metrics.nearest_pair(gaps[first_touch])
            pose = env.payload_poses.numpy()
            if time[k] >= lift_start:  # where each pad sits on the payload, against where it sat at the lift start
                pads = metrics.rotate_into_frame(pose[:, 3:7], env.pad_poses.numpy()[:, :, :3] - pose[:, None, :3])
                first = alive & np.isnan(pad_start[:, 0, 0])
                pad_start[first] = pads[first]
                shift = pads - pad_start
                trace.pad_shift[alive] = shift[alive]
                slid = alive[:, None] & np.isnan(trace.pad_slide_time) & (np.linalg.norm(shift, axis=2) > metrics.PAD_SLIDE_DISTANCE)
                trace.pad_slide_time[slid] = time[k]
            velocity = env.payload_velocities.numpy()
            trace.payload_position[:, k] = pose[:, :3]
            trace.payload_rotation[:, k] = pose[:, 3:7]
            trace.payload_linear_velocity[:, k] = velocity[:, :3]
            trace.payload_angular_velocity[:, k] = velocity[:, 3:6]
            trace.command[:, k] = env.active_commands.numpy()
            trace.normal_force[:, k] = env.pad_normal_force.numpy()
            if record_replay and round_index == 0 and alive[0]:
                _record_replay_sample(env, bodies_per_world, replay)
            ended |= finishing
            if progress is not None:
                progress(1)
        for index in range(len(masses)):
            worlds = slice(index * block, index * block + take)
            parts[index].append(_take(trace, worlds, time))
            lost_parts[index].append(np.where(lost, chosen, -1)[worlds])
    recorded = {f"replay_{name}": np.array(samples) for name, samples in replay.items()} if record_replay else {}
    results = []
    for index, mass in enumerate(masses):
        traces = metrics.concatenate(parts[index])
        summary = _summary(traces, env, scene, config, policy, mass, block)
        if losing and (losing_blocks is None or losing_blocks[index]):
            lost_robot = np.concatenate(lost_parts[index])
            summary["robot_loss"] = {
                "time": float(env.config.robot_loss_time),
                "lost_episodes": int((lost_robot >= 0).sum()),
                "lost_per_robot": [int(n) for n in np.bincount(lost_robot[lost_robot >= 0], minlength=R)],
                "lost_robot": [int(r) for r in lost_robot],
            }
        results.append(EvaluationResult(summary, traces, control_dt=dt, env=env, **(recorded if index == 0 else {})))
    return results


def _summary(traces: metrics.EpisodeTraces, env: PLMEnv, scene: ResolvedScene, config: EvaluationConfig, policy: Policy,
             mass: float, world_count: int) -> dict:
    """:func:`decplm.evaluation_metrics.summarize` of one configuration's traces and what ran them."""
    summary = metrics.summarize(traces, config.windows)
    summary.update(
        robots=env.robot_count,
        payload=scene.payload,
        mass=mass,
        policy=policy.name,
        seed=config.seed,
        device=_device_label(env),
        episode_length=traces.time.shape[0] * env.config.control_dt,
        world_count=world_count,
        contact_heights=[round(float(z), 4) for z in env.payload_T_contact_frame.numpy()[0, :, 2] + float(env.payload_rest_height.numpy()[0])],
        low_level=getattr(env.low_level, "provenance", None),
        arm_reference={name: getattr(env.config, name) for name in ARM_REFERENCE_FIELDS},
    )
    changed = solver_changes(env.config.solver)
    if changed:
        summary["solver"] = changed
    return summary


_REPLAY_FIELDS = ("body_q", "time", "command", "target_pose", "pad_position", "pad_force")


def _record_replay_sample(env: PLMEnv, bodies_per_world: int, replay: dict[str, list[np.ndarray]], sensed: bool = True) -> None:
    """Append world 0's state now to each of the replay's lists (a host read: the evaluation loop's, not the step's);
    before the first step (``sensed`` False) no contact has been sensed and the pad forces are 0."""
    replay["body_q"].append(env.state_0.body_q.numpy()[:bodies_per_world].copy())
    replay["time"].append(env.episode_time.numpy()[0].copy())
    replay["command"].append(env.active_commands.numpy()[0].copy())
    replay["target_pose"].append(env.target_payload_poses.numpy()[0].copy())
    replay["pad_position"].append(env.pad_poses.numpy()[0, :, :3].copy())
    forces = env.pad_normal_force.numpy()[0]
    replay["pad_force"].append(forces.copy() if sensed else np.zeros_like(forces))


def _allocate(W: int, T: int, R: int) -> metrics.EpisodeTraces:
    return metrics.EpisodeTraces(
        time=np.zeros(T),
        alive=np.zeros((W, T), dtype=bool),
        payload_position=np.zeros((W, T, 3), dtype=np.float32),
        payload_rotation=np.zeros((W, T, 4), dtype=np.float32),
        payload_linear_velocity=np.zeros((W, T, 3), dtype=np.float32),
        payload_angular_velocity=np.zeros((W, T, 3), dtype=np.float32),
        command=np.zeros((W, T, 4), dtype=np.float32),
        rest_height=np.zeros(W, dtype=np.float32),
        normal_force=np.zeros((W, T, R), dtype=np.float32),
        payload_dropped=np.zeros(W, dtype=bool),
        robot_fallen=np.zeros((W, R), dtype=bool),
        robot_contact=np.zeros((W, R), dtype=bool),
        unstable=np.zeros(W, dtype=bool),
        robot_contact_time=np.full(W, np.nan),
        least_robot_gap=np.full(W, np.nan),
        pad_shift=np.full((W, R, 3), np.nan, dtype=np.float32),
        pad_slide_time=np.full((W, R), np.nan),
        robot_contact_pair=np.full((W, 2), -1, dtype=np.int64),
    )


def _take(trace: metrics.EpisodeTraces, worlds: slice, time: np.ndarray) -> metrics.EpisodeTraces:
    fields = {name: getattr(trace, name)[worlds] for name in metrics.EpisodeTraces.__dataclass_fields__ if name != "time"}
    return metrics.EpisodeTraces(time=time, **fields)


def report(result: EvaluationResult, commit: str) -> dict:
    """The ``eval plm`` JSON (SPEC 7 keys first, then counts and settings; ``contact_heights`` is each pad's height
    above the ground [m] as the scene placed it)."""
    s = result.summary
    keys = ("lin_vel_error", "ang_vel_error", "height_error", "drop_rate", "fall_rate", "normal_force_per_robot",
            "episodes", "robots", "payload", "mass", "policy", "seed", "device")
    from decplm.provenance import software_versions

    out = {key: s[key] for key in keys}
    out["commit"] = commit
    out["software"] = software_versions()
    out.update({key: value for key, value in s.items() if key not in out})
    return out
