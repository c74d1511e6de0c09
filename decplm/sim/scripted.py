"""A scripted pinch-and-lift controller: proof that contact-only pinching works in this simulator.

Each control step it reads the state on the host (it is a test and demo tool, not part of the fast path),
places each pad's goal on its contact frame pushed ``squeeze`` metres into the surface and raised with the
lift schedule, solves the arm's inverse kinematics in the robot's current base frame, and writes the
high-level actions (arm offsets; zero base command) that reach those joint targets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from decplm.kernels.action_layout import ACTION_SIZE, ARM_ACTIONS
from decplm.usd.robot import D1_JOINT_LIMITS, RobotConfig, build_link_specs, nominal_leg_angles, pad_pose_in_base


@dataclass(frozen=True)
class ScriptedPinchConfig:
    """Timeline of the scripted pinch and lift."""

    approach_time: float = 1.0
    """Seconds to bring the pads from their ready pose onto the surface."""
    squeeze_time: float = 1.0
    """Seconds to ramp the squeeze up."""
    squeeze: float = 0.03
    """How far past the surface each pad's goal sits [m]; the arm's PD turns it into normal force."""
    lift_start: float = 2.0
    """Episode time [s] at which lifting starts."""
    lift_time: float = 2.0
    """Seconds to raise the pads by ``lift_height``."""
    lift_height: float = 0.15
    """Lift [m]."""


def _matrix(pose: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(pose[3:7]).as_matrix()
    m[:3, 3] = pose[:3]
    return m


class ScriptedPinchLift:
    """Drives a :class:`decplm.sim.plm_env.PLMEnv` through pinch, squeeze and lift with IK on the host."""

    def __init__(self, env, config: ScriptedPinchConfig = ScriptedPinchConfig()):
        self.env = env
        self.config = config
        self.links = build_link_specs(RobotConfig(arm_preset=env.scene.description.arm_preset))
        self.legs = nominal_leg_angles()
        self.lower = np.array([lo for lo, _ in D1_JOINT_LIMITS])
        self.upper = np.array([hi for _, hi in D1_JOINT_LIMITS])
        self.arm = env.arm_ready_pose.numpy().astype(np.float64)
        self.start_payload = env.payload_poses.numpy().astype(np.float64)

    def schedule(self, t: float) -> tuple[float, float]:
        """(lift [m], squeeze [m]) at episode time ``t``: negative squeeze = short of the surface."""
        c = self.config
        if t < c.approach_time:
            return 0.0, -0.03 * (1.0 - t / c.approach_time)
        squeeze = c.squeeze * min(1.0, (t - c.approach_time) / c.squeeze_time)
        lift = c.lift_height * float(np.clip((t - c.lift_start) / c.lift_time, 0.0, 1.0))
        return lift, squeeze

    def actions(self) -> np.ndarray:
        """``(world, robot, 9)`` actions for the env's current state."""
        env = self.env
        base = env.base_poses.numpy()
        pl_T_cf = env.payload_T_contact_frame.numpy()
        contact_pose = env.arm_contact_pose.numpy()
        times = env.episode_time.numpy()
        out = np.zeros((env.world_count, env.robot_count, ACTION_SIZE), dtype=np.float32)
        for w in range(env.world_count):
            lift, squeeze = self.schedule(float(times[w]))
            target = _matrix(self.start_payload[w])
            target[2, 3] += lift
            for r in range(env.robot_count):
                base_m = _matrix(base[w, r])
                cf = target @ _matrix(pl_T_cf[w, r])
                goal = np.linalg.inv(base_m) @ np.append(cf[:3, 3] + squeeze * cf[:3, 0], 1.0)
                normal = base_m[:3, :3].T @ cf[:3, 0]
                up = base_m[:3, :3].T @ cf[:3, 2]
                guess = np.clip(self.arm[w, r], self.lower + 1e-6, self.upper - 1e-6)

                def residual(a):
                    pose = pad_pose_in_base(self.links, np.concatenate([self.legs, a]))
                    return np.concatenate([(pose[:3, 3] - goal[:3]) * 10, pose[:3, 0] - normal, 0.3 * (pose[:3, 2] - up), 0.01 * (a - guess)])

                self.arm[w, r] = least_squares(residual, guess, bounds=(self.lower, self.upper)).x
                out[w, r, ARM_ACTIONS] = (self.arm[w, r] - contact_pose[w, r]) / env.config.arm_action_scale
        return out

    def run(self, seconds: float, on_step=None) -> None:
        """Step the env for ``seconds`` with scripted actions; ``on_step(env)`` after each step."""
        import warp as wp

        steps = int(round(seconds / self.env.config.control_dt))
        for _ in range(steps):
            self.env.actions.assign(self.actions())
            self.env.step()
            if on_step is not None:
                on_step(self.env)
        wp.synchronize()
