"""The authored USD is right: prims, schemas, masses, limits, payload mass properties, scenes, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdPhysics

from decplm.errors import DecplmError, ForceClosureError, UsdFormatError
from decplm.usd.payload import make_payload, read_payload_usd, write_payload_usd
from decplm.usd.robot import (
    D1_JOINT_LIMITS,
    GO2_CALF_LIMIT,
    JOINT_NAMES,
    RobotConfig,
    build_link_specs,
    write_robot_usd,
)
from decplm.usd.scene import SceneConfig, build_scene_stage, read_scene, write_scene_usd


@pytest.fixture(scope="module")
def robot_stage(tmp_path_factory):
    path = write_robot_usd(tmp_path_factory.mktemp("robot") / "robot.usda", RobotConfig(arm_preset="sim"))
    return Usd.Stage.Open(str(path))


def _bodies(stage):
    return [p for p in stage.Traverse() if p.HasAPI(UsdPhysics.RigidBodyAPI)]


def test_robot_prims_and_schemas(robot_stage):
    root = robot_stage.GetDefaultPrim()
    assert root.GetPath() == "/Robot" and root.HasAPI(UsdPhysics.ArticulationRootAPI)
    names = {p.GetName() for p in _bodies(robot_stage)}
    expected = {"base", "arm_base"} | {f"{leg}_{part}" for leg in ("FL", "FR", "RL", "RR") for part in ("hip", "thigh", "calf")}
    expected |= {f"arm_link{i}" for i in range(1, 7)}
    assert names == expected
    for leg in ("FL", "FR", "RL", "RR"):
        foot = robot_stage.GetPrimAtPath(f"/Robot/{leg}_calf/{leg}_foot")
        assert foot.IsA(UsdGeom.Sphere) and foot.HasAPI(UsdPhysics.CollisionAPI)
    pad = robot_stage.GetPrimAtPath("/Robot/arm_link6/pad")
    assert pad.IsA(UsdGeom.Cube) and pad.HasAPI(UsdPhysics.CollisionAPI)
    revolute = [p for p in robot_stage.Traverse() if p.IsA(UsdPhysics.RevoluteJoint)]
    assert len(revolute) == 18
    assert sorted(p.GetName() for p in revolute) == sorted(JOINT_NAMES)
    for joint in revolute:
        drive = UsdPhysics.DriveAPI(joint, "angular")
        assert drive and drive.GetStiffnessAttr().Get() > 0 and drive.GetMaxForceAttr().Get() > 0
    for body in _bodies(robot_stage):
        mass = UsdPhysics.MassAPI(body)
        assert mass.GetMassAttr().Get() > 0
        assert all(v > 0 for v in mass.GetDiagonalInertiaAttr().Get())
    # Friction materials are bound for physics.
    material = robot_stage.GetPrimAtPath("/World/Looks/pad_rubber")
    assert UsdPhysics.MaterialAPI(material).GetDynamicFrictionAttr().Get() == pytest.approx(0.9)


def test_robot_mass_matches_facts(robot_stage):
    bodies = _bodies(robot_stage)
    mass = {p.GetName(): UsdPhysics.MassAPI(p).GetMassAttr().Get() for p in bodies}
    go2 = sum(v for k, v in mass.items() if not k.startswith("arm"))
    arm = sum(v for k, v in mass.items() if k.startswith("arm"))
    assert go2 == pytest.approx(15.206, rel=0.02)  # Menagerie Go2 without rotors, facts §1.3
    assert arm == pytest.approx(3.0, rel=0.02)  # facts §2.5: 3.0-3.2 kg


def test_joint_limits_are_degrees_in_usd(robot_stage):
    calf = UsdPhysics.RevoluteJoint(robot_stage.GetPrimAtPath("/Robot/joints/FL_calf_joint"))
    assert calf.GetLowerLimitAttr().Get() == pytest.approx(math.degrees(GO2_CALF_LIMIT[0]), abs=1e-3)
    assert calf.GetUpperLimitAttr().Get() == pytest.approx(-48.0, abs=0.01)
    j2 = UsdPhysics.RevoluteJoint(robot_stage.GetPrimAtPath("/Robot/joints/arm_joint2"))
    assert j2.GetUpperLimitAttr().Get() == pytest.approx(math.degrees(D1_JOINT_LIMITS[1][1]), abs=1e-3)


def test_arm_presets_differ_only_in_strength(tmp_path):
    sim = {l.name: l for l in build_link_specs(RobotConfig("sim"))}
    d1 = {l.name: l for l in build_link_specs(RobotConfig("d1"))}
    assert d1["arm_link1"].effort_limit == pytest.approx(3.3) and d1["arm_link6"].effort_limit == pytest.approx(1.7)
    assert sim["arm_link1"].effort_limit > 5 * d1["arm_link1"].effort_limit
    assert sim["FL_calf"].effort_limit == d1["FL_calf"].effort_limit
    with pytest.raises(DecplmError, match="unknown arm preset"):
        RobotConfig("strong")


@pytest.mark.parametrize("kind", ["box", "log", "barrel", "couch"])
def test_payload_mass_properties(kind, tmp_path):
    payload = make_payload(kind)
    com, inertia = payload.mass_properties()
    assert np.all(np.linalg.eigvalsh(inertia) > 0)
    if kind == "box":  # analytic solid box
        x, y, z = 1.0, 1.5, 0.7
        np.testing.assert_allclose(np.diag(inertia), 2.0 / 12 * np.array([y * y + z * z, x * x + z * z, x * x + y * y]), rtol=1e-6)
        np.testing.assert_allclose(com, 0.0, atol=1e-9)
    if kind == "barrel":  # solid cylinder, r 0.3, h 0.9 (64-gon: within 0.5 %)
        r, h, m = 0.3, 0.9, 3.0
        np.testing.assert_allclose(np.diag(inertia), [m * (3 * r * r + h * h) / 12] * 2 + [m * r * r / 2], rtol=5e-3)
    if kind == "couch":
        # Volumes: seat 1.8·0.8·0.4 = 0.576 at (y 0, z −0.2), back 1.8·0.2·0.4 = 0.144 at (y −0.3, z 0.2),
        # two arms 0.2·0.6·0.25 = 0.03 each at (y 0.1, z 0.125); total 0.78 m³.
        expected_y = (0.144 * -0.3 + 0.06 * 0.1) / 0.78
        expected_z = (0.576 * -0.2 + 0.144 * 0.2 + 0.06 * 0.125) / 0.78
        np.testing.assert_allclose(com, [0.0, expected_y, expected_z], atol=1e-9)
    path = write_payload_usd(tmp_path / f"{kind}.usda", payload)
    again = read_payload_usd(path)
    assert again.mass == pytest.approx(payload.mass)
    np.testing.assert_allclose(again.mass_properties()[1], inertia, rtol=1e-3, atol=1e-6)


def test_payload_usd_written_with_plain_pxr_is_read(tmp_path):
    stage = Usd.Stage.CreateNew(str(tmp_path / "crate.usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    body = UsdGeom.Xform.Define(stage, "/Crate")
    stage.SetDefaultPrim(body.GetPrim())
    UsdPhysics.RigidBodyAPI.Apply(body.GetPrim())
    UsdPhysics.MassAPI.Apply(body.GetPrim()).CreateMassAttr(4.0)
    cube = UsdGeom.Cube.Define(stage, "/Crate/shell")
    cube.CreateSizeAttr(2.0)
    cube.AddScaleOp().Set((0.3, 0.4, 0.35))  # 0.6 x 0.8 x 0.7 m
    UsdPhysics.CollisionAPI.Apply(cube.GetPrim())
    stage.Save()
    payload = read_payload_usd(tmp_path / "crate.usda")
    np.testing.assert_allclose(payload.bounds[1] - payload.bounds[0], [0.6, 0.8, 0.7], atol=1e-6)
    assert payload.mass == 4.0


def test_bad_payload_files_fail_clearly(tmp_path):
    with pytest.raises(UsdFormatError, match="does not exist"):
        read_payload_usd(tmp_path / "nope.usda")
    (tmp_path / "garbage.usda").write_text("#usda 1.0\nthis is not usd {{{")
    with pytest.raises(UsdFormatError, match="cannot read"):
        read_payload_usd(tmp_path / "garbage.usda")
    stage = Usd.Stage.CreateNew(str(tmp_path / "plain.usda"))
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/Thing").GetPrim())
    UsdGeom.Cube.Define(stage, "/Thing/cube")
    stage.Save()
    with pytest.raises(UsdFormatError, match="not a UsdPhysics rigid body"):
        read_payload_usd(tmp_path / "plain.usda")
    UsdPhysics.RigidBodyAPI.Apply(stage.GetPrimAtPath("/Thing"))
    stage.Save()
    with pytest.raises(UsdFormatError, match="no mass"):
        read_payload_usd(tmp_path / "plain.usda")
    UsdPhysics.MassAPI.Apply(stage.GetPrimAtPath("/Thing")).CreateMassAttr(1.0)
    stage.Save()
    with pytest.raises(UsdFormatError, match="no collision shapes"):
        read_payload_usd(tmp_path / "plain.usda")


def test_bad_scene_input_fails_clearly(tmp_path):
    with pytest.raises(DecplmError, match="between 1 and 10"):
        SceneConfig(robot_count=0)
    with pytest.raises(DecplmError, match="between 1 and 10"):
        SceneConfig(robot_count=11)
    with pytest.raises(DecplmError, match="unknown payload 'piano'"):
        build_scene_stage(SceneConfig(payload="piano"))
    with pytest.raises(ForceClosureError, match="1 pad"):
        build_scene_stage(SceneConfig(payload="box", robot_count=1))
    with pytest.raises(UsdFormatError, match="not a decplm scene"):
        read_scene(write_payload_usd(tmp_path / "p.usda", make_payload("box")))


SCENES = [("box", n) for n in range(2, 11)] + [("log", 2), ("barrel", 3), ("couch", 5)]


@pytest.mark.parametrize("payload,count", SCENES)
def test_scene_layout(payload, count, tmp_path):
    path = write_scene_usd(tmp_path / "scene.usda", SceneConfig(payload=payload, robot_count=count))
    scene = read_scene(path)
    assert scene.robot_count == count
    stage = Usd.Stage.Open(str(path))
    assert len([p for p in stage.Traverse() if p.IsA(UsdPhysics.RevoluteJoint)]) == 18 * count
    # Every contact frame's +x points into the payload (towards its vertical axis) and is horizontal.
    positions = scene.pl_T_cf[:, :3, 3]
    normals = scene.pl_T_cf[:, :3, 0]
    assert np.all(np.abs(normals[:, 2]) < 1e-6)
    assert np.all(np.einsum("ij,ij->i", normals[:, :2], -positions[:, :2]) > 0)
    # Robot 0 is nearest the footprint's top-right corner; the rest go clockwise (angles decrease).
    angles = np.unwrap(np.arctan2(positions[:, 1], positions[:, 0]))
    assert np.all(np.diff(angles) < 0)
    assert np.all(angles[0] - angles[-1] < 2 * np.pi)
    # The nominal base sits behind its frame, facing it, at the standoff distance.
    offsets = scene.cf_T_base[:, :3, 3]
    assert np.all(offsets[:, 0] < -0.4) and np.allclose(offsets[:, 1], 0.0, atol=1e-6)


def test_a_rewritten_scene_is_read_anew(tmp_path):
    """USD caches opened layers; writing the same path again must not leave readers with the old contents."""
    path = tmp_path / "scene.usda"
    write_scene_usd(path, SceneConfig(payload="box", robot_count=2, mass=2.0))
    first = read_scene(path)
    stage = Usd.Stage.Open(str(path))  # keep the layer alive in USD's registry
    write_scene_usd(path, SceneConfig(payload="box", robot_count=2, mass=5.0))
    assert first.payload_mass == 2.0 and read_scene(path).payload_mass == 5.0
    assert stage is not None


def test_contact_height_puts_every_pad_there(tmp_path):
    """The default puts the pads at the payload's mid-height (the 0.7 m box's 0.35 m); a contact height puts them
    there and keeps each base at its standoff behind its frame; one out of reach names the reachable band."""
    default = read_scene(write_scene_usd(tmp_path / "mid.usda", SceneConfig(payload="box", robot_count=2)))
    np.testing.assert_allclose(default.pl_T_cf[:, 2, 3] + default.payload_rest_height, 0.35, atol=1e-6)
    high = read_scene(write_scene_usd(tmp_path / "high.usda", SceneConfig(payload="box", robot_count=2, contact_height=0.44)))
    np.testing.assert_allclose(high.pl_T_cf[:, 2, 3] + high.payload_rest_height, 0.44, atol=1e-6)
    np.testing.assert_allclose(high.pl_T_cf[:, :2, 3], default.pl_T_cf[:, :2, 3], atol=1e-6)  # the same spread round the box
    assert np.all(high.cf_T_base[:, 0, 3] < -0.4) and np.allclose(high.cf_T_base[:, 1, 3], 0.0, atol=1e-6)
    for height in (0.6, 0.1, math.nan):
        with pytest.raises(DecplmError, match=r"out of reach on this payload: pads go from 0\.29 to 0\.45 m"):
            build_scene_stage(SceneConfig(payload="box", robot_count=2, contact_height=height))
