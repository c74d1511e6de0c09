"""How far the arm's joints must move to lift the pad straight up from its contact pose (host kinematics only).

``python scripts/probe_lift_kinematics.py`` prints, for contact heights 0 to 0.3 m above the standing base and lifts
of 0.1-0.3 m: whether inverse kinematics reaches the raised pad with its normal kept, the largest joint change
from the contact pose [rad] (the high level's arm action is that change over ``PLMEnvConfig.arm_action_scale``,
0.5 rad a unit, explored with a noise of 0.1 unit), and how far the pad strays from the vertical line at the
joint-space midpoint of the move (whether a straight line in joint space would serve as a lift reference)."""

from __future__ import annotations

import numpy as np

from decplm.usd.robot import RobotConfig, build_link_specs, nominal_leg_angles, pad_pose_in_base
from decplm.usd.scene import plan_arm, plan_arm_lift


def main() -> None:
    links = build_link_specs(RobotConfig(arm_preset="sim"))
    legs = nominal_leg_angles()
    for height in (0.0, 0.1, 0.2, 0.3):
        plan = plan_arm(links, height)
        start = pad_pose_in_base(links, np.concatenate([legs, plan.contact_pose]))[:3, 3]
        cells = [f"contact {height:+.2f} m above the base"]
        for lift in (0.1, 0.2, 0.3):
            target = start + np.array([0.0, 0.0, lift])
            arm = plan_arm_lift(links, plan.contact_pose, lift)
            pad = pad_pose_in_base(links, np.concatenate([legs, arm]))
            midpoint = pad_pose_in_base(links, np.concatenate([legs, 0.5 * (plan.contact_pose + arm)]))[:3, 3]
            cells.append(
                f"lift {lift:.1f} m: misses {100 * np.linalg.norm(pad[:3, 3] - target):.1f} cm, normal·x {pad[0, 0]:.3f}, "
                f"largest joint change {np.abs(arm - plan.contact_pose).max():.2f} rad, midpoint off the line "
                f"{100 * np.linalg.norm(midpoint - start - [0.0, 0.0, lift / 2]):.1f} cm"
            )
        print(" | ".join(cells))


if __name__ == "__main__":
    main()
