"""Authored scenes load into Newton correctly and behave physically on the Warp CPU device."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from decplm.usd.robot import (
    D1_JOINT_LIMITS,
    GO2_CALF_LENGTH,
    GO2_CALF_LIMIT,
    GO2_HIP_OFFSET,
    GO2_THIGH_LENGTH,
    GO2_THIGH_OFFSET,
    JOINT_NAMES,
    LEG_NAMES,
    RobotConfig,
    build_link_specs,
    nominal_leg_angles,
    standing_base_height,
)
from decplm.usd.scene import SceneConfig, write_scene_usd
from tests.helpers import Stepper


@pytest.fixture(scope="module")
def two_robot_scene(tmp_path_factory):
    from decplm.sim.scene import load_scene

    path = write_scene_usd(tmp_path_factory.mktemp("scene") / "box2.usda", SceneConfig(payload="box", robot_count=2))
    return load_scene(path, world_count=2, device="cpu")


def _quat_to_matrix(q):
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def test_model_layout(two_robot_scene):
    scene = two_robot_scene
    model = scene.model
    assert scene.world_count == 2 and scene.robot_count == 2
    labels = list(model.body_label)
    assert labels[scene.base_body[1, 1]].endswith("robot_1/base")
    assert labels[scene.payload_body[1]].endswith("/World/payload")
    # 2 robots x (free joint 7 + 18 revolute) + payload free joint 7, per world.
    assert model.joint_coord_count == 2 * (2 * (7 + 18) + 7)
    assert np.unique(scene.joint_q_index).size == scene.joint_q_index.size


def test_joint_limits_round_trip_in_radians(two_robot_scene):
    scene = two_robot_scene
    lower = scene.model.joint_limit_lower.numpy()
    upper = scene.model.joint_limit_upper.numpy()
    dof = scene.joint_qd_index[1, 1]
    names = list(JOINT_NAMES)
    calf = dof[names.index("RR_calf_joint")]
    assert lower[calf] == pytest.approx(GO2_CALF_LIMIT[0], abs=1e-5)
    assert upper[calf] == pytest.approx(GO2_CALF_LIMIT[1], abs=1e-5)
    j5 = dof[names.index("arm_joint5")]
    assert (lower[j5], upper[j5]) == pytest.approx(D1_JOINT_LIMITS[4], abs=1e-5)
    # Drive gains: authored per degree, simulated per radian.
    ke = scene.model.joint_target_ke.numpy()
    assert ke[dof[names.index("FL_thigh_joint")]] == pytest.approx(RobotConfig().leg_stiffness, rel=1e-5)


def test_foot_positions_follow_the_link_lengths(two_robot_scene):
    import newton

    scene = two_robot_scene
    model = scene.model
    state = model.state()
    newton.eval_fk(model, model.joint_q, model.joint_qd, state)
    body_q = state.body_q.numpy()
    q = model.joint_q.numpy()
    labels = list(model.body_label)
    legs = nominal_leg_angles().reshape(4, 3)
    for robot in range(2):
        base = body_q[scene.base_body[0, robot]]
        base_rotation = _quat_to_matrix(base[3:])
        for leg_index, leg in enumerate(LEG_NAMES):
            sx = 1.0 if leg[0] == "F" else -1.0
            sy = 1.0 if leg[1] == "L" else -1.0
            hip, thigh, calf = q[scene.joint_q_index[0, robot, leg_index * 3 : leg_index * 3 + 3]]
            np.testing.assert_allclose([hip, thigh, calf], legs[leg_index], atol=1e-6)
            # Foot frame by hand: hip offset, then Rx(hip)·[thigh offset + Ry(thigh)·[thigh + Ry(calf)·calf]].
            foot = np.array([sx * GO2_HIP_OFFSET[0], sy * GO2_HIP_OFFSET[1], 0.0]) + _rx(hip) @ (
                np.array([0.0, sy * GO2_THIGH_OFFSET, 0.0])
                + _ry(thigh) @ (np.array([0.0, 0.0, -GO2_THIGH_LENGTH]) + _ry(calf) @ np.array([0.0, 0.0, -GO2_CALF_LENGTH]))
            )
            expected = base[:3] + base_rotation @ foot
            calf_index = labels.index(labels[scene.base_body[0, robot]].replace("/base", f"/{leg}_calf"))
            calf_pose = body_q[calf_index]
            simulated = calf_pose[:3] + _quat_to_matrix(calf_pose[3:]) @ np.array([0.0, 0.0, -GO2_CALF_LENGTH])
            np.testing.assert_allclose(simulated, expected, atol=1e-3)


def test_robots_stand_and_payload_rests(two_robot_scene):
    scene = two_robot_scene
    stepper = Stepper(scene)
    q0 = stepper.joint_q()
    stepper.run(2.0)
    q = stepper.joint_q()
    assert np.all(np.isfinite(q))
    expected = standing_base_height(build_link_specs(RobotConfig()))
    for world in range(2):
        for robot in range(2):
            start = scene.root_q_index[world, robot]
            assert abs(q[start + 2] - expected) < 0.03, f"base height {q[start + 2]:.3f} m vs {expected:.3f} m"
            up = _quat_to_matrix(q[start + 3 : start + 7])[:, 2]
            assert up[2] > math.cos(math.radians(10)), "robot tipped over"
            # It stood where it was placed (no walking away).
            assert np.linalg.norm(q[start : start + 2] - q0[start : start + 2]) < 0.05
        p = scene.payload_q_index[world]
        np.testing.assert_allclose(q[p : p + 3], q0[p : p + 3], atol=2e-3)
    assert np.abs(stepper.joint_qd()[-6:]).max() < 0.05  # the last world's payload is still


SPAWN_CASES = [("box", n) for n in range(2, 11)] + [("log", 2), ("barrel", 3), ("couch", 5)]


def _overlapping_pairs(scene, joint_q=None) -> list[tuple[str, str]]:
    """Pairs of different owners (robot_i, payload) with contacts within the 1 cm detection gap."""
    import newton
    import warp as wp

    model = scene.model
    state = model.state()
    q = model.joint_q if joint_q is None else wp.array(joint_q, dtype=wp.float32, device=model.device)
    newton.eval_fk(model, q, model.joint_qd, state)
    pipeline = newton.CollisionPipeline(model)
    contacts = pipeline.contacts()
    pipeline.collide(state, contacts)
    n = int(contacts.rigid_contact_count.numpy()[0])
    shape_body = model.shape_body.numpy()
    labels = list(model.body_label)

    def owner(shape: int) -> str:
        body = shape_body[shape]
        if body < 0:
            return "ground"
        label = labels[body]
        return label.split("/")[2] if label.startswith("/World/robot_") else "payload"

    pairs = {
        tuple(sorted((owner(a), owner(b))))
        for a, b in zip(contacts.rigid_contact_shape0.numpy()[:n], contacts.rigid_contact_shape1.numpy()[:n])
    }
    return sorted(p for p in pairs if "ground" not in p and p[0] != p[1])


@pytest.mark.parametrize("payload,count", SPAWN_CASES)
def test_no_overlap_at_spawn(payload, count, tmp_path):
    from decplm.sim.scene import load_scene

    path = write_scene_usd(tmp_path / "s.usda", SceneConfig(payload=payload, robot_count=count))
    scene = load_scene(path, 1, "cpu", with_solver=False)  # collision detection alone: no MuJoCo-Warp model
    assert scene.solver is None and "solver_s" not in scene.timings
    assert not (bad := _overlapping_pairs(scene)), f"overlapping at spawn: {bad}"
    # The axis the payload may roll about without tilting (the drop check's): the log's length, nothing else's.
    axis = scene.payload_roll_axis()
    expected = (1.0, 0.0, 0.0) if payload == "log" else (0.0, 0.0, 0.0)
    np.testing.assert_allclose(np.abs(axis), expected, atol=1e-6)


def test_payload_roll_axis_is_a_lying_cylinder_or_capsule_alone():
    import newton
    from scipy.spatial.transform import Rotation

    from decplm.sim.scene import payload_roll_axis

    lying = Rotation.from_rotvec([0.0, np.pi / 2, 0.0]).as_quat()  # x, y, z, w: Newton's cylinder z onto the payload's x
    cylinder, capsule, box = (int(newton.GeoType.CYLINDER), int(newton.GeoType.CAPSULE), int(newton.GeoType.BOX))
    np.testing.assert_allclose(payload_roll_axis([cylinder], [lying]), (1.0, 0.0, 0.0), atol=1e-6)
    np.testing.assert_allclose(payload_roll_axis([capsule], [lying]), (1.0, 0.0, 0.0), atol=1e-6)
    assert payload_roll_axis([cylinder], [(0.0, 0.0, 0.0, 1.0)]) == (0.0, 0.0, 0.0)  # a barrel standing
    assert payload_roll_axis([box], [lying]) == (0.0, 0.0, 0.0)
    assert payload_roll_axis([cylinder, box], [lying, lying]) == (0.0, 0.0, 0.0)


def test_overlap_check_sees_a_robot_pushed_into_the_payload(two_robot_scene):
    scene = two_robot_scene
    q = scene.model.joint_q.numpy().copy()
    start = scene.root_q_index[0, 0]
    payload = scene.payload_q_index[0]
    q[start : start + 2] += 0.5 * (q[payload : payload + 2] - q[start : start + 2])  # halfway to the payload
    assert ("payload", "robot_0") in _overlapping_pairs(scene, q)


def test_contact_capacities_grow_with_the_team_and_explicit_ones_are_kept(tmp_path):
    from decplm.sim.scene import SolverConfig, contact_capacities, load_scene

    capacities = {}
    for count in (2, 10):
        path = write_scene_usd(tmp_path / f"s{count}.usda", SceneConfig(payload="box", robot_count=count))
        scene = load_scene(path, 2, "cpu")
        data = scene.solver.mjw_data
        capacities[count] = (int(data.njmax), int(data.naconmax) // 2)
        assert capacities[count] == (scene.solver_config.njmax, scene.solver_config.nconmax)
    # 10 robots pinching a box made ~247 constraint rows and ~167 contacts per world (a fixed 150 overflowed).
    assert capacities[10][0] >= 400 and capacities[10][1] >= 250
    assert capacities[2][0] < 200  # the 2-robot solver does not launch its per-row kernels over 600 rows
    assert capacities[2] == contact_capacities(2, 1)
    explicit = load_scene(tmp_path / "s2.usda", 1, "cpu", SolverConfig(njmax=300, nconmax=120))
    assert (int(explicit.solver.mjw_data.njmax), int(explicit.solver.mjw_data.naconmax)) == (300, 120)


def test_solver_settings_reach_mujoco_warp(tmp_path):
    from decplm.sim.scene import SolverConfig, load_scene

    path = write_scene_usd(tmp_path / "s2.usda", SceneConfig(payload="box", robot_count=2))

    def value(field):  # a scalar, or a per-world Warp array of them
        return float(np.ravel(field.numpy() if hasattr(field, "numpy") else field)[0])

    default_model = load_scene(path, 1, "cpu").solver.mjw_model
    default = default_model.opt
    assert (int(default.iterations), int(default.ls_iterations)) == (SolverConfig.iterations, SolverConfig.ls_iterations)
    assert value(default.tolerance) == pytest.approx(1e-6) and value(default.ls_tolerance) == pytest.approx(0.01)  # Newton's
    assert default_model.is_sparse  # "auto" at 54 degrees of freedom
    assert int(default.solver) == int(mujoco.mjtSolver.mjSOL_NEWTON)
    config = SolverConfig(iterations=7, tolerance=1e-5, ls_tolerance=0.05, jacobian="dense", algorithm="cg")
    model = load_scene(path, 1, "cpu", config).solver.mjw_model
    opt = model.opt
    assert int(opt.iterations) == 7 and not model.is_sparse
    assert int(opt.solver) == int(mujoco.mjtSolver.mjSOL_CG)
    assert value(opt.tolerance) == pytest.approx(1e-5) and value(opt.ls_tolerance) == pytest.approx(0.05)


def test_solver_config_rejects_unknown_choices():
    from decplm.errors import DecplmError
    from decplm.sim.scene import SolverConfig

    refused = (({"algorithm": "gauss"}, "algorithm"), ({"cone": "round"}, "cone"), ({"jacobian": "full"}, "jacobian"),
               ({"integrator": "leapfrog"}, "integrator"), ({"iterations": 0}, "iterations"),
               ({"ls_iterations": 0}, "ls_iterations"))
    for bad, named in refused:
        with pytest.raises(DecplmError, match=named):
            SolverConfig(**bad)
    assert SolverConfig(algorithm="cg", jacobian="dense", cone="pyramidal").algorithm == "cg"


def test_physics_step_keeps_the_50_hz_control_step():
    """A physics step changes the substeps, never the policies' rate: PLMEnvConfig derives them, and refuses what
    does not make up the 0.02 s control step in an even number of substeps."""
    from dataclasses import replace

    from decplm.errors import DecplmError
    from decplm.sim.plm_env import PLMEnvConfig
    from decplm.sim.scene import SolverConfig

    assert PLMEnvConfig().substeps == 4 and PLMEnvConfig().control_dt == pytest.approx(0.02)
    faster = PLMEnvConfig(solver=SolverConfig(physics_dt=0.01))
    assert faster.substeps == 2 and faster.control_dt == pytest.approx(0.02)
    assert PLMEnvConfig(solver=SolverConfig(physics_dt=0.0025)).substeps == 8
    with pytest.raises(DecplmError, match="into an even number of substeps.*it makes 3"):
        PLMEnvConfig(solver=SolverConfig(physics_dt=0.02 / 3))
    with pytest.raises(DecplmError, match="it makes 1"):
        PLMEnvConfig(solver=SolverConfig(physics_dt=0.02))
    with pytest.raises(DecplmError, match="positive"):
        PLMEnvConfig(solver=SolverConfig(physics_dt=0.0))
    # An override of the physics step alone on a resolved config (a run's env overrides) names the fix.
    with pytest.raises(DecplmError, match="substeps 4 x physics_dt 0.01 s is not the 0.02 s control step: give substeps 2"):
        replace(PLMEnvConfig(), solver=SolverConfig(physics_dt=0.01))
    assert replace(PLMEnvConfig(), solver=SolverConfig(physics_dt=0.01), substeps=None).substeps == 2
