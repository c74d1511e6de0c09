"""The frozen low-level locomotion policy inside the pinch-lift-move step.

:class:`FrozenLocomotionController` implements :class:`decplm.sim.plm_env.LowLevelController`: every control
step it assembles each robot's 54-number locomotion observation from the PLM environment's gathered state and the
high level's base command (``decplm.kernels.locomotion``), runs the frozen 3×128 ELU MLP as Warp kernels
(:class:`decplm.sim.policy_weights.FrozenMLP`), and writes leg targets ``q_nominal + 0.25·clip(a)``. Everything is
preallocated and launched on the device, so the whole step stays capturable in a graph. The low-level policy sees
the robot's state without observation noise (the noise model belongs to the high level's inputs).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import warp as wp

from decplm.checkpoints import file_sha256, load_checkpoint
from decplm.errors import CheckpointMismatchError
from decplm.kernels import locomotion
from decplm.sim.policy_weights import FrozenMLP, MLPWeights, mlp_weights_from_state_dict
from decplm.usd.robot import ARM_FOLDED, nominal_leg_angles

# Nothing differentiates through these kernels: no adjoint code to generate and compile (a cold start compiles
# every module of the step).
wp.set_module_options({"enable_backward": False})

ACTION_SCALE = 0.25
"""Leg target offset per unit action [rad] (Isaac Lab Go2)."""
ACTION_CLIP = 100.0
"""Clip on raw actions before scaling [-] (rsl_rl's default)."""


@wp.kernel
def _legs_from_actions_kernel(
    actions: wp.array3d(dtype=float),
    nominal: wp.array(dtype=float),
    scale: float,
    clip: float,
    leg_targets: wp.array3d(dtype=float),
    last_actions: wp.array3d(dtype=float),
):
    world, robot, joint = wp.tid()
    a = actions[world, robot, joint]
    if not wp.isfinite(a):
        a = 0.0
    a = wp.clamp(a, -clip, clip)
    leg_targets[world, robot, joint] = nominal[joint] + scale * a
    last_actions[world, robot, joint] = a


@wp.kernel
def _clear_reset_rows_kernel(reset_mask: wp.array(dtype=wp.int32), last_actions: wp.array3d(dtype=float)):
    world, robot, joint = wp.tid()
    if reset_mask[world] != 0:
        last_actions[world, robot, joint] = 0.0


class FrozenLocomotionController:
    """The trained low-level policy, frozen, for ``world_count × robot_count`` robots."""

    def __init__(self, weights: MLPWeights, world_count: int, robot_count: int, device):
        if weights.input_size != locomotion.OBSERVATION_SIZE or weights.output_size != 12:
            raise CheckpointMismatchError(
                f"low-level policy maps {weights.input_size} -> {weights.output_size}; the locomotion layout needs "
                f"{locomotion.OBSERVATION_SIZE} -> 12"
            )
        shape = (world_count, robot_count)
        self.policy = FrozenMLP(weights, world_count, robot_count, device)
        self.critic_scratch = wp.zeros((*shape, locomotion.CRITIC_SIZE), dtype=float, device=device)
        self.last_actions = wp.zeros((*shape, 12), dtype=float, device=device)
        self.foot_contact = wp.zeros((*shape, 4), dtype=wp.int32, device=device)
        nominal = np.concatenate([nominal_leg_angles(), np.asarray(ARM_FOLDED)]).astype(np.float32)
        self.nominal = wp.array(nominal, dtype=float, device=device)
        self.provenance: dict[str, Any] | None = None
        """Where the weights came from (``source`` file, its ``sha256``, ``git_commit``, ``iteration``), when
        loaded by :meth:`from_checkpoint`; evaluation reports it."""

    @classmethod
    def from_checkpoint(
        cls, source: str | Path | dict, world_count: int, robot_count: int, device
    ) -> FrozenLocomotionController:
        """Load the actor of a ``decplm train locomotion`` checkpoint.

        ``source`` is a checkpoint file (a locomotion one, or a high-level one that bundles its low level: see
        :func:`low_level_bundle`) or a bundle already read."""
        checkpoint = source if isinstance(source, dict) else low_level_bundle(source)
        activation = checkpoint.get("config", {}).get("model", {}).get("activation", "elu")
        controller = cls(mlp_weights_from_state_dict(checkpoint["model"], activation=activation), world_count, robot_count, device)
        controller.provenance = {key: checkpoint.get(key) for key in ("source", "sha256", "git_commit", "iteration")}
        return controller

    def state_buffers(self) -> dict[str, wp.array]:
        """What it carries from one step to the next, saved with the env's state (:meth:`decplm.sim.plm_env.PLMEnv.state_dict`):
        ``last_actions`` ``(world, robot, 12)``, the clipped actions of the last step that its next observation holds
        (the foot contacts stay zero, its other buffers are rewritten each step)."""
        return {"last_actions": self.last_actions}

    def compute(self, env) -> None:
        team, act = env.team, env.actuation
        wp.launch(_clear_reset_rows_kernel, dim=self.last_actions.shape, inputs=[env.episode.reset_mask], outputs=[self.last_actions], device=env.device)
        locomotion.assemble_locomotion_observations(
            base_poses=team.base_poses, base_velocities=team.base_velocities, joint_positions=team.joint_positions,
            joint_velocities=team.joint_velocities, nominal_joint_positions=self.nominal, commands=act.base_commands,
            last_actions=self.last_actions, foot_contact=self.foot_contact, observations=self.policy.inputs,
            critic_observations=self.critic_scratch,
        )
        self.policy.evaluate()
        wp.launch(
            _legs_from_actions_kernel, dim=self.last_actions.shape,
            inputs=[self.policy.outputs, self.nominal, ACTION_SCALE, ACTION_CLIP], outputs=[act.leg_targets, self.last_actions], device=env.device,
        )


BUNDLE_KEYS = ("format_version", "git_commit", "software", "iteration", "observation_layout", "action_size", "agent_count", "model")
"""What a high-level checkpoint keeps of its low-level one (besides the network config): enough to run and export it."""


def is_locomotion_checkpoint(checkpoint: dict[str, Any]) -> bool:
    """Whether a loaded checkpoint is a ``decplm train locomotion`` one: its actor maps the locomotion
    observation (:data:`decplm.kernels.locomotion.OBSERVATION_FIELDS`, names and sizes) to 12 leg actions."""
    policy = [(str(name), int(size)) for name, size in checkpoint.get("observation_layout", {}).get("policy", [])]
    return policy == list(locomotion.OBSERVATION_FIELDS) and checkpoint.get("action_size") == locomotion.ACTION_SIZE


def low_level_bundle(path: str | Path) -> dict[str, Any]:
    """The frozen low-level policy a high-level checkpoint carries, read from ``path``.

    A high-level run keeps the low level it trained on inside its own checkpoints (``checkpoint["low_level"]``,
    ~0.35 MB: the locomotion checkpoint's networks, layout and commit, without its optimizer), so that resuming,
    evaluating or exporting it later uses that policy even after the file it came from was replaced (as
    ``assets/policies/locomotion.pt`` is whenever a better one is shipped). ``sha256`` is the source file's hash.

    Args:
        path: a ``decplm train locomotion`` checkpoint, or a high-level checkpoint that bundles one (its bundle
            is returned as it is).

    Raises:
        CheckpointMismatchError: the file is neither, or its actor is not a locomotion policy.
    """
    checkpoint = load_checkpoint(path)
    if isinstance(checkpoint.get("low_level"), dict):
        return checkpoint["low_level"]
    if not is_locomotion_checkpoint(checkpoint):
        policy = checkpoint.get("observation_layout", {}).get("policy", [])
        raise CheckpointMismatchError(
            f"{path} is not a low-level locomotion checkpoint (policy observation of {sum(int(s) for _, s in policy)} "
            f"numbers and {checkpoint.get('action_size')} actions; the locomotion policy maps "
            f"{locomotion.OBSERVATION_SIZE} -> 12), nor a high-level one that bundles it"
        )
    bundle = {key: checkpoint[key] for key in BUNDLE_KEYS if key in checkpoint}
    bundle["config"] = {"model": checkpoint.get("config", {}).get("model", {})}
    bundle["sha256"] = file_sha256(path)
    bundle["source"] = str(path)
    return bundle

