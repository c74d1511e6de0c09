"""The arm's inverse kinematics on the device: the reference of ``PLMEnvConfig.arm_reference_ik``.

Each control step, for every robot, a few damped Gauss-Newton iterations move a warm-started arm pose toward one that
puts the pad on its goal (the contact frame the robot is shown, ``bT_cf``, pushed in by the ramped squeeze and raised
with the target payload height) with its normal along the frame's and its up axis near the frame's: the residual
:class:`decplm.sim.scripted.ScriptedPinchLift` minimizes on the host with scipy, here as a Warp kernel so that it runs
inside the captured step. From the squeeze on, the goal's frame is held fixed in the base frame; the kernel also
writes a base velocity reference that walks the base back as the pad's push drives it off (the base hold), turns it
back to the frame's heading, can carry it with the payload's commanded motion (the feed-forward, off), and raises the
goal by the payload's shortfall (the lift hold). The chain is the D1 arm's
(:func:`decplm.usd.robot.build_link_specs`): a fixed mount, six revolute joints about X, Y or Z, each after a
translation, then the pad's offset along link 6's +x.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from decplm.kernels.frames import rotate_planar, yaw_of_quat

# Nothing differentiates through these kernels: no adjoint code to generate and compile (a cold start compiles
# every module of the step).
wp.set_module_options({"enable_backward": False})

vec6 = wp.types.vector(length=6, dtype=wp.float32)
mat66 = wp.types.matrix(shape=(6, 6), dtype=wp.float32)
vec9 = wp.types.vector(length=9, dtype=wp.float32)
mat96 = wp.types.matrix(shape=(9, 6), dtype=wp.float32)

POSITION_WEIGHT = wp.constant(10.0)
"""Residual weight of the pad position [1/m], as the scripted controller's."""
UP_WEIGHT = wp.constant(0.3)
"""Residual weight of the pad's up axis (the normal's is 1), as the scripted controller's."""
STEP_REGULARIZATION = wp.constant(0.01)
"""Weight of the pull toward the previous step's solution (damps the iteration, picks one of the redundant poses)."""
POSE_REGULARIZATION = wp.constant(0.05)
"""Weight of the pull toward the contact pose: keeps the redundant wrist roll pair (joints 4 and 6) from drifting."""
DAMPING = wp.constant(0.05)
"""Levenberg-Marquardt damping added to the Gauss-Newton matrix's diagonal (keeps a step near a joint limit or a
singular pose small)."""
MAX_STEP = wp.constant(0.1)
"""Largest change [rad] of one joint in one iteration (a trust region: a full step can flip the wrist)."""
FINITE_DIFFERENCE = wp.constant(1.0e-3)
"""Joint step [rad] of the forward-difference Jacobian (float32)."""
HEIGHT_GAIN = 2.0
"""Lift hold [-]: the goal is raised this many times how far the payload's rise in the base frame (the shown
frame's height against where it was shown when the squeeze started) falls short of the target's; 1 cm short raises
the goal 2 cm. The arm's PD sags under the payload (0.05-0.09 rad on the shoulder and elbow with 1 kg a pad):
without it the payload stopped ~7 cm under a 0.18 m target, with it 2.5-4 cm (zero action, randomized, 2 kg; gain
4 oscillated). Only with frames refreshed every step, as the base hold."""
MAX_HEIGHT_OFFSET = wp.constant(0.1)
"""Largest height offset [m] of the lift hold (it only adds: a payload above the target is left to the policy)."""
BASE_HOLD_GAIN = 3.0
"""Base hold [1/s]: the base velocity command per metre the shown contact frame has moved off the held one since the
squeeze started (in the base's x-y plane, along the held frame's normal, the drift across it at :data:`BASE_HOLD_TANGENTIAL_GAIN`);
1 cm asks for 0.03 m/s toward the payload. Only where the frame is refreshed every control step (``cf+``): a frame
held between refreshes (``cf_init``'s annealing) would keep asking for the same walk until the next one."""
BASE_FEEDFORWARD = 0.0
"""Share [-] of the base velocity a base rigidly held to its contact frame would have under the payload's command
(the contact-frame command, ``v_cf`` and ``w_z``, carried to the base: ``v_cf + w_z x (base - frame)`` in the base's
axes, and ``w_z``) that the base command gets on top of the holds; zero until the move starts. Off: under the
evaluation protocol (box, 2 robots, 2 kg, 16 episodes, zero action, the stage-2 low level) a share of 0, 0.25, 0.5
and 1 gave linear-velocity errors of 0.235, 0.224, 0.194 and 0.147 m/s but drops in 6, 19, 69 and 94 % of the
episodes: the low level walks the two robots too unevenly to keep the pinch, so the policy learns the carry on a
reference that stands and holds (height error 0.016 m). Only with frames refreshed every step, as the base hold."""
BASE_HOLD_TANGENTIAL_GAIN = 0.0
"""Base hold along the payload's face [1/s]: the base command per metre the shown frame has drifted across its normal
(``PLMEnvConfig.arm_reference_tangential_hold_gain``, whose default this is): none. The pad's push drives the base back
along the normal, and that is what the base hold walks back; a drift along the face is mostly the payload turning in
the pinch (the two pads' pushes are a couple wherever they are not opposite each other), and following it took away
the arms' resistance to the turn. Measured with the heading hold below (zero action, 32 randomized worlds, phase 2's
payloads, 30 s, 2 robots): following all of it (this gain equal to the base hold's), lift within 3 cm at 6 s 0.61 and
42 of 70 episodes run their full 14 s; following none, 0.76 and 49 of 65."""
BASE_YAW_GAIN = 2.0
"""Base heading hold [1/s]: the yaw-rate command per radian the shown contact frame's normal has turned off the held
one's about the base's z since the squeeze started (the base has turned the other way). The pad's push, off the
base's axis, turns every robot the same way round the payload: with the translation hold alone the bases had turned
14 deg on average by 6 s (0.3 deg with this hold; zero action, 16 randomized worlds), the pads slid round the
payload's faces, and the payload dropped while held after the lift. Same measure as above, following none of the
drift along the face: without this hold lift 0.47 and 36 of 73 full episodes, 23 drops between 6 and 14 s; with it
0.76, 49 of 65, 10 drops. Only with frames refreshed every step, as the base hold."""


@wp.func
def _axis(code: int) -> wp.vec3:
    if code == 0:
        return wp.vec3(1.0, 0.0, 0.0)
    if code == 1:
        return wp.vec3(0.0, 1.0, 0.0)
    return wp.vec3(0.0, 0.0, 1.0)


@wp.func
def pad_frame(q: vec6, mount: wp.vec3, origins: wp.array(dtype=wp.vec3), axes: wp.array(dtype=int), pad_offset: float) -> wp.transform:
    """The pad frame in the base frame for arm angles ``q``."""
    frame = wp.transform(mount, wp.quat_identity())
    for j in range(6):
        frame = wp.transform_multiply(frame, wp.transform(origins[j], wp.quat_from_axis_angle(_axis(axes[j]), q[j])))
    return wp.transform_multiply(frame, wp.transform(wp.vec3(pad_offset, 0.0, 0.0), wp.quat_identity()))


@wp.func
def _residual(frame: wp.transform, goal: wp.vec3, normal: wp.vec3, up: wp.vec3, row: int) -> float:
    rotation = wp.transform_get_rotation(frame)
    if row < 3:
        return POSITION_WEIGHT * (wp.transform_get_translation(frame) - goal)[row]
    if row < 6:
        return (wp.quat_rotate(rotation, wp.vec3(1.0, 0.0, 0.0)) - normal)[row - 3]
    return UP_WEIGHT * (wp.quat_rotate(rotation, wp.vec3(0.0, 0.0, 1.0)) - up)[row - 6]


@wp.func
def _solve(h: mat66, g: vec6) -> vec6:
    """``h⁻¹ g`` for a symmetric positive definite ``h`` (Cholesky)."""
    lower = mat66()
    for i in range(6):
        for j in range(i + 1):
            total = h[i, j]
            for k in range(j):
                total -= lower[i, k] * lower[j, k]
            if i == j:
                lower[i, j] = wp.sqrt(wp.max(total, 1.0e-12))
            else:
                lower[i, j] = total / lower[j, j]
    y = vec6()
    for i in range(6):
        total = g[i]
        for k in range(i):
            total -= lower[i, k] * y[k]
        y[i] = total / lower[i, i]
    x = vec6()
    for ii in range(6):
        i = 5 - ii
        total = y[i]
        for k in range(i + 1, 6):
            total -= lower[k, i] * x[k]
        x[i] = total / lower[i, i]
    return x


GRIP_MARGIN = 2.5
"""Grip loop (``PLMEnvConfig.arm_reference_grip_gain``): the normal force [N] it asks of a pad per newton of the
load along the payload's face (the pad's tangential force). A robot does not know the pad-payload friction, so the
margin is against the lowest the training draws (μ 0.6: 2.5 N a newton is a safety of 1.5 there, 2.5 at μ 1)."""
GRIP_FLOOR = 20.0
"""Grip loop: the least normal force [N] it asks of a pad, whatever its load (a pinch must survive the moves'
accelerations and the pushes before the load shows in the pad's tangential force)."""
GRIP_MAX_DEPTH = wp.constant(0.06)
"""Grip loop: the farthest [m] it pushes the pad goal past the squeeze reference's; it takes back at most the
reference's own push (the goal never leaves the frame's outside)."""


@wp.func
def grip_depth(
    depth: float, pad_force: wp.vec3, pad_pose: wp.transform, gain: float, margin: float, floor: float, dt: float, pushed: float
) -> float:
    """One control step of the grip loop: the pad goal's extra depth [m] moves by ``gain`` [m/(N s)] times ``dt`` [s]
    times how far the pad's normal force falls short of ``max(floor, margin × tangential force)``, clamped to
    ``[−pushed, GRIP_MAX_DEPTH]`` (``pushed``: the squeeze reference's own push [m]). The forces are the payload's on
    the pad (world frame); the normal one presses along the pad's −x. A non-finite force leaves the depth."""
    outward = wp.quat_rotate(wp.transform_get_rotation(pad_pose), wp.vec3(1.0, 0.0, 0.0))
    normal = -wp.dot(pad_force, outward)
    tangential = wp.length(pad_force + normal * outward)
    if not (wp.isfinite(normal) and wp.isfinite(tangential)):
        return depth
    target = wp.max(floor, margin * tangential)
    return wp.clamp(depth + gain * dt * (target - wp.max(normal, 0.0)), -pushed, GRIP_MAX_DEPTH)


@wp.kernel
def arm_ik_reference_kernel(
    shown_contact_frames: wp.array2d(dtype=wp.transform),
    contact_frame_commands: wp.array2d(dtype=wp.vec4),
    episode_step: wp.array(dtype=wp.int32),
    episode_time: wp.array(dtype=float),
    target_payload_poses: wp.array(dtype=wp.transform),
    payload_rest_height: wp.array(dtype=float),
    arm_contact_pose: wp.array3d(dtype=float),
    lower: wp.array3d(dtype=float),
    upper: wp.array3d(dtype=float),
    mount: wp.vec3,
    origins: wp.array(dtype=wp.vec3),
    axes: wp.array(dtype=int),
    pad_offset: float,
    squeeze: float,
    squeeze_share: wp.array2d(dtype=float),
    squeeze_start: float,
    squeeze_ramp: float,
    iterations: int,
    base_hold_gain: float,
    base_yaw_gain: float,
    tangential_gain: float,
    feedforward: float,
    height_gain: float,
    pad_forces: wp.array2d(dtype=wp.vec3),
    pad_poses: wp.array2d(dtype=wp.transform),
    grip_gain: float,
    grip_margin: float,
    grip_floor: float,
    control_dt: float,
    hold: wp.array2d(dtype=wp.transform),
    lift: wp.array2d(dtype=wp.vec2),
    grip: wp.array2d(dtype=float),
    solution: wp.array3d(dtype=float),
    base_reference: wp.array2d(dtype=wp.vec3),
):
    world, robot = wp.tid()
    fresh = episode_step[world] == 0
    # The goal's frame: until the squeeze starts, the frame as shown (the approach), at the height it was shown at the
    # episode's first step (the base settles after a reset, and the frame's own height then would put the pad lower
    # on the payload, at the shoulder's limit); from then on, that frame fixed in the base frame (a rigid hold).
    # Following the shown frame through the squeeze closes a positive loop: the pad's push moves the base back, the
    # frame moves away in the base frame, the goal with it, and the arm reaches on until a joint limit (the shoulder
    # at 1.57 rad within 0.5 s of the lift, then the wrist's rolls take over and the pinch slides).
    shown = shown_contact_frames[world, robot]
    if fresh:
        hold[world, robot] = shown
    elif episode_time[world] < squeeze_start:
        origin = wp.transform_get_translation(shown)
        height = wp.transform_get_translation(hold[world, robot])[2]
        hold[world, robot] = wp.transform(wp.vec3(origin[0], origin[1], height), wp.transform_get_rotation(shown))
    raised = wp.transform_get_translation(target_payload_poses[world])[2] - payload_rest_height[world]
    # lift = (the shown frame's height when the squeeze started, the goal's height offset [m]): the offset is the
    # height gain times how far the payload's rise in the base frame falls short of the target's (the arm's sag).
    if fresh or episode_time[world] < squeeze_start:
        lift[world, robot] = wp.vec2(wp.transform_get_translation(shown)[2], 0.0)
    else:
        rise = wp.transform_get_translation(shown)[2] - lift[world, robot][0]
        offset = wp.clamp(height_gain * (raised - rise), 0.0, MAX_HEIGHT_OFFSET)
        lift[world, robot] = wp.vec2(lift[world, robot][0], offset)
    cf = hold[world, robot]
    # The base's share of the hold: walk back toward where the frame was held, as far as the base has been pushed off
    # along the frame's normal (a drift along the payload's face is the payload turning; BASE_HOLD_TANGENTIAL_GAIN).
    drift = wp.transform_get_translation(shown) - wp.transform_get_translation(cf)
    shown_normal = wp.quat_rotate(wp.transform_get_rotation(shown), wp.vec3(1.0, 0.0, 0.0))
    held_normal = wp.quat_rotate(wp.transform_get_rotation(cf), wp.vec3(1.0, 0.0, 0.0))
    across = wp.normalize(wp.vec3(held_normal[0], held_normal[1], 0.0))
    along_normal = wp.dot(drift, across) * across
    walk = base_hold_gain * along_normal + tangential_gain * (drift - along_normal)
    # The heading hold: the signed angle from the held normal to the shown one about the base's z.
    turn = wp.atan2(
        held_normal[0] * shown_normal[1] - held_normal[1] * shown_normal[0], held_normal[0] * shown_normal[0] + held_normal[1] * shown_normal[1]
    )
    hold_command = wp.where(
        episode_time[world] < squeeze_start, wp.vec3(0.0), wp.vec3(walk[0], walk[1], base_yaw_gain * turn)
    )
    # The feed-forward: the velocity of a base rigidly held to the shown frame as the frame moves by its command.
    command = contact_frame_commands[world, robot]
    frame_origin = wp.transform_get_translation(shown)
    carried = rotate_planar(yaw_of_quat(wp.transform_get_rotation(shown)), wp.vec3(command[0], command[1], 0.0))
    carried = carried + wp.vec3(command[2] * frame_origin[1], -command[2] * frame_origin[0], command[2])
    base_reference[world, robot] = hold_command + feedforward * carried
    q = vec6()
    for j in range(6):
        q[j] = wp.where(fresh, arm_contact_pose[world, robot, j], solution[world, robot, j])
    previous = q
    rotation = wp.transform_get_rotation(cf)
    normal = wp.quat_rotate(rotation, wp.vec3(1.0, 0.0, 0.0))
    up = wp.quat_rotate(rotation, wp.vec3(0.0, 0.0, 1.0))
    s = wp.clamp((episode_time[world] - squeeze_start) / squeeze_ramp, 0.0, 1.0)
    pushed = s * squeeze * squeeze_share[world, robot]
    # The grip loop: from the lift start (the squeeze ramped in), the pad goal goes deeper while the pad presses less
    # than its load asks (last step's forces), and backs off while it presses more.
    if grip_gain > 0.0:
        depth = float(0.0)
        if not fresh and episode_time[world] >= squeeze_start + squeeze_ramp:
            depth = grip_depth(grip[world, robot], pad_forces[world, robot], pad_poses[world, robot], grip_gain, grip_margin,
                               grip_floor, control_dt, pushed)
        grip[world, robot] = depth
        pushed = pushed + depth
    goal = wp.transform_get_translation(cf) + wp.vec3(0.0, 0.0, raised + lift[world, robot][1]) + pushed * normal
    for _ in range(iterations):
        frame = pad_frame(q, mount, origins, axes, pad_offset)
        r0 = vec9()
        for row in range(9):
            r0[row] = _residual(frame, goal, normal, up, row)
        jacobian = mat96()
        for j in range(6):
            stepped = q
            stepped[j] = q[j] + FINITE_DIFFERENCE
            moved = pad_frame(stepped, mount, origins, axes, pad_offset)
            for row in range(9):
                jacobian[row, j] = (_residual(moved, goal, normal, up, row) - r0[row]) / FINITE_DIFFERENCE
        h = mat66()
        g = vec6()
        for j in range(6):
            for jj in range(6):
                total = float(0.0)
                for row in range(9):
                    total += jacobian[row, j] * jacobian[row, jj]
                h[j, jj] = total
            gradient = float(0.0)
            for row in range(9):
                gradient += jacobian[row, j] * r0[row]
            h[j, j] = h[j, j] + STEP_REGULARIZATION * STEP_REGULARIZATION + POSE_REGULARIZATION * POSE_REGULARIZATION + DAMPING
            g[j] = (
                gradient + STEP_REGULARIZATION * STEP_REGULARIZATION * (q[j] - previous[j])
                + POSE_REGULARIZATION * POSE_REGULARIZATION * (q[j] - arm_contact_pose[world, robot, j])
            )
        # A joint at a limit that the descent direction (−g) pushes past is held there: its row and column leave the
        # system, so the other joints do not count on it moving (a projected Gauss-Newton step).
        for j in range(6):
            low = lower[world, robot, 12 + j]
            high = upper[world, robot, 12 + j]
            if (q[j] >= high - 1.0e-4 and g[j] < 0.0) or (q[j] <= low + 1.0e-4 and g[j] > 0.0):
                for jj in range(6):
                    h[j, jj] = 0.0
                    h[jj, j] = 0.0
                h[j, j] = 1.0
                g[j] = 0.0
        step = _solve(h, g)
        finite = True
        for j in range(6):
            finite = finite and wp.isfinite(step[j])
        if finite:  # a singular step (a non-finite shown frame) keeps the last pose
            for j in range(6):
                q[j] = wp.clamp(q[j] - wp.clamp(step[j], -MAX_STEP, MAX_STEP), lower[world, robot, 12 + j], upper[world, robot, 12 + j])
    for j in range(6):
        solution[world, robot, j] = q[j]


def arm_chain(links) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(mount (3,), origins (6, 3), axis codes (6,))`` of the arm chain from the base to ``arm_link6``
    (axis codes 0, 1, 2 for X, Y, Z), from :func:`decplm.usd.robot.build_link_specs`'s links."""
    by_name = {link.name: link for link in links}
    chain, name = [], "arm_link6"
    while by_name[name].parent is not None:
        chain.append(by_name[name])
        name = by_name[name].parent
    chain.reverse()
    fixed = [link for link in chain if link.joint_type == "fixed"]
    joints = [link for link in chain if link.joint_type == "revolute"]
    if len(joints) != 6 or len(fixed) != 1 or chain[0] is not fixed[0]:
        raise ValueError("the arm chain must be one fixed mount and six revolute joints")
    mount = np.asarray(fixed[0].joint_origin, dtype=np.float32)
    origins = np.array([link.joint_origin for link in joints], dtype=np.float32)
    axes = np.array(["XYZ".index(link.axis) for link in joints], dtype=np.int32)
    return mount, origins, axes


def solve_arm_ik(
    shown_contact_frames: wp.array, contact_frame_commands: wp.array, episode_step: wp.array, episode_time: wp.array,
    target_payload_poses: wp.array, payload_rest_height: wp.array, arm_contact_pose: wp.array, lower: wp.array, upper: wp.array,
    chain: tuple, pad_offset: float, squeeze: float, squeeze_share: wp.array, squeeze_start: float, squeeze_ramp: float, iterations: int,
    base_hold_gain: float, base_yaw_gain: float, tangential_gain: float, feedforward: float, height_gain: float,
    hold: wp.array, lift: wp.array, solution: wp.array, base_reference: wp.array,
    grip: wp.array | None = None, pad_forces: wp.array | None = None, pad_poses: wp.array | None = None,
    grip_gain: float = 0.0, grip_margin: float = GRIP_MARGIN, grip_floor: float = GRIP_FLOOR, control_dt: float = 0.02,
) -> None:
    """Advance ``solution`` ``(world, robot, 6)`` [rad] by ``iterations`` Gauss-Newton steps toward the pad goal
    (module docstring); a world at its first step starts from ``arm_contact_pose``. ``hold`` ``(world, robot)``
    keeps the shown frame until ``squeeze_start`` [s], the goal's frame from then on; ``base_reference``
    ``(world, robot)`` vec3 gets ``base_hold_gain`` [1/s] times the shown frame's drift off it along its normal
    plus ``tangential_gain`` [1/s] times the rest (x, y [m/s]) and ``base_yaw_gain`` [1/s] times the turn of its normal about the
    base's z (w_z [rad/s]), both 0 before the squeeze, plus ``feedforward`` [-] times the base velocity that
    ``contact_frame_commands`` ``(world, robot)`` vec4 (:func:`decplm.kernels.commands.compute_contact_frame_commands`)
    asks of a base held to the shown frame. ``lift`` ``(world, robot)`` vec2 keeps the lift hold's state (the shown
    frame's height at the squeeze start [m], the goal's height offset [m]: ``height_gain`` [-] times the rise's
    shortfall). The pad goal is pushed ``squeeze`` [m] times ``squeeze_share`` ``(world, robot)`` [-]
    (:func:`decplm.usd.contacts.balanced_squeeze_shares`) past the frame, and with ``grip_gain`` [m/(N s)] > 0 by
    the grip loop's depth on top (:func:`grip_depth`, from the lift start, kept in ``grip`` ``(world, robot)`` [m]:
    ``pad_forces`` (world frame [N], the last step's) and ``pad_poses`` give each pad's normal and tangential force,
    ``control_dt`` [s] the step). ``chain`` is :func:`arm_chain`'s, as device arrays ``(mount vec3, origins, axes)``."""
    mount, origins, axes = chain
    if grip_gain > 0 and (grip is None or pad_forces is None or pad_poses is None):
        raise ValueError("the grip loop needs grip, pad_forces and pad_poses")
    if grip is None:  # the loop is off: placeholders the kernel does not read
        grip = wp.zeros(solution.shape[:2], dtype=float, device=solution.device)
        pad_forces = wp.zeros(solution.shape[:2], dtype=wp.vec3, device=solution.device)
        pad_poses = wp.zeros(solution.shape[:2], dtype=wp.transform, device=solution.device)
    wp.launch(
        arm_ik_reference_kernel, dim=solution.shape[:2],
        inputs=[shown_contact_frames, contact_frame_commands, episode_step, episode_time, target_payload_poses, payload_rest_height,
                arm_contact_pose, lower, upper, mount, origins, axes, pad_offset, squeeze, squeeze_share, squeeze_start, squeeze_ramp,
                iterations, base_hold_gain, base_yaw_gain, tangential_gain, feedforward, height_gain, pad_forces, pad_poses,
                grip_gain, grip_margin, grip_floor, control_dt],
        outputs=[hold, lift, grip, solution, base_reference], device=solution.device,
    )
