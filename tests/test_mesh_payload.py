"""Payloads from mesh files: the same payload as the built-in one for a cube and a cylinder, a concave crate
decomposed and lifted, bad files refused in one line, the CLI's --mesh and --payload FILE.obj, evaluation, training
configs and sweeps on a mesh."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import trimesh
from pxr import Usd, UsdGeom, UsdPhysics

from decplm.errors import DecplmError, ForceClosureError, MeshFormatError
from decplm.usd.contacts import check_force_closure, place_contact_frames
from decplm.usd.mesh_payload import MeshPayloadConfig, read_mesh_payload
from decplm.usd.payload import SMALL_BOX_SIZE, make_barrel, make_box, read_payload_usd, write_payload_usd
from decplm.usd.scene import SceneConfig, build_scene_stage, read_scene, write_scene_usd

FAST = MeshPayloadConfig(decomposition_iterations=30, decomposition_resolution=500, seed=0)
"""CoACD cut short: enough for a crate of two blocks, about half a second."""


def l_crate() -> trimesh.Trimesh:
    """An L-shaped crate, 0.8 m long (x): in its y-z profile a 0.5 x 0.5 m block with a 0.2 m wide, 0.3 m tall
    step on its -y side, 0.8 m tall there. The pads of two robots go on its ±y faces at the block's height, so
    the pinch axis runs along the profile and the step shifts the centre of mass along it."""
    profile = np.array([(-0.25, 0.0), (0.25, 0.0), (0.25, 0.5), (-0.05, 0.5), (-0.05, 0.8), (-0.25, 0.8)])
    triangles = np.array([(0, 1, 2), (0, 2, 3), (0, 3, 4), (0, 4, 5)])
    mesh = trimesh.creation.extrude_triangulation(profile, triangles, 0.8)  # profile in x-y, extruded along z
    turn = np.eye(4)
    turn[:3, :3] = [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]  # (a, b, c) -> (c, a, b)
    mesh.apply_transform(turn)
    return mesh


@pytest.fixture(scope="module")
def mesh_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("meshes")
    trimesh.creation.box(extents=SMALL_BOX_SIZE).export(folder / "box.obj")
    # The barrel's cylinder written as a CAD tool might: in millimetres, +y up, off-centre.
    cylinder = trimesh.creation.cylinder(radius=300.0, height=900.0, sections=64)
    to_y_up = np.eye(4)
    to_y_up[:3, :3] = [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]  # z -> y
    cylinder.apply_transform(to_y_up)
    cylinder.apply_translation((1000.0, 250.0, -40.0))
    cylinder.export(folder / "barrel.stl")
    l_crate().export(folder / "crate.ply")
    return folder


def _assert_same_payload(mesh_payload, built_in, robot_counts):
    np.testing.assert_allclose(mesh_payload.bounds, built_in.bounds, atol=1e-6)
    assert mesh_payload.rest_height == pytest.approx(built_in.rest_height, abs=1e-6)
    (com, inertia), (com0, inertia0) = mesh_payload.mass_properties(), built_in.mass_properties()
    np.testing.assert_allclose(com, com0, atol=1e-6)
    np.testing.assert_allclose(inertia, inertia0, rtol=1e-4, atol=1e-7)
    for count in robot_counts:
        frames, frames0 = place_contact_frames(mesh_payload, count), place_contact_frames(built_in, count)
        np.testing.assert_allclose(frames.positions, frames0.positions, atol=0.005)
        np.testing.assert_allclose(frames.normals, frames0.normals, atol=0.02)
        forces = check_force_closure(frames.positions, frames.normals, mesh_payload.mass, com).normal_forces
        forces0 = check_force_closure(frames0.positions, frames0.normals, built_in.mass, com0).normal_forces
        np.testing.assert_allclose(forces, forces0, rtol=0.02, atol=0.1)


def test_a_cube_mesh_is_the_built_in_box(mesh_dir):
    payload = read_mesh_payload(mesh_dir / "box.obj", 2.0)
    assert payload.kind == "mesh" and len(payload.shapes) == 1  # convex: its hull
    _assert_same_payload(payload, make_box(SMALL_BOX_SIZE, mass=2.0), robot_counts=(2, 3))


def test_a_cylinder_mesh_in_mm_and_y_up_is_the_built_in_barrel(mesh_dir):
    payload = read_mesh_payload(mesh_dir / "barrel.stl", 3.0, MeshPayloadConfig(unit="mm", up_axis="+y"))
    assert len(payload.shapes) == 1 and len(payload.shapes[0].vertices) == 128  # the 64-gon's hull, kept whole
    _assert_same_payload(payload, make_barrel(mass=3.0), robot_counts=(3,))
    # Read as the file says (metres, z up) it is 900 m across: refused, naming the unit.
    with pytest.raises(MeshFormatError, match="900 m across read in 'm'.*give the file's unit"):
        read_mesh_payload(mesh_dir / "barrel.stl", 3.0)


def test_a_concave_crate_decomposes_into_convex_parts_and_keeps_its_own_mass_properties(mesh_dir, tmp_path):
    payload = read_mesh_payload(mesh_dir / "crate.ply", 2.0, FAST)
    assert len(payload.shapes) > 1
    volumes = [trimesh.Trimesh(s.vertices, s.faces).volume for s in payload.shapes]
    assert all(trimesh.Trimesh(s.vertices, s.faces).is_convex for s in payload.shapes)
    assert sum(volumes) == pytest.approx(0.248, rel=0.05)  # 0.8 m x (0.25 + 0.06) m² of profile
    # Centre of mass from the profile: block 0.25 m² at (y 0, z 0.25), step 0.06 m² at (y -0.15, z 0.65), in the
    # frame centred on the 0.5 x 0.8 m bounding box (z 0.4).
    com, inertia = payload.mass_properties()
    np.testing.assert_allclose(com, [0.0, -0.15 * 0.06 / 0.31, (0.25 * 0.25 + 0.06 * 0.65) / 0.31 - 0.4], atol=1e-6)
    np.testing.assert_allclose(payload.bounds, [[-0.4, -0.25, -0.4], [0.4, 0.25, 0.4]], atol=0.01)
    # The USD file: convex collision meshes, the crate itself as visual geometry only, its mass properties back.
    path = write_payload_usd(tmp_path / "crate.usda", payload)
    stage = Usd.Stage.Open(str(path))
    colliders = [p for p in stage.Traverse() if p.HasAPI(UsdPhysics.CollisionAPI)]
    assert len(colliders) == len(payload.shapes)
    assert all(p.GetAttribute("newton:maxHullVertices").Get() >= 8 for p in colliders)
    visual = stage.GetPrimAtPath("/Payload/visual")
    assert visual.IsA(UsdGeom.Mesh) and not visual.HasAPI(UsdPhysics.CollisionAPI)
    again = read_payload_usd(path)
    np.testing.assert_allclose(again.mass_properties()[0], com, atol=1e-6)
    np.testing.assert_allclose(again.mass_properties()[1], inertia, rtol=1e-5, atol=1e-8)


@pytest.mark.slow
def test_a_team_of_two_lifts_the_concave_crate_with_the_scripted_controller(mesh_dir, tmp_path):
    """Two robots pinch the L-shaped crate on its ±y faces (their pads on its convex parts' hulls in MuJoCo) and
    the scripted controller lifts it >= 10 cm and holds it (the lift ends at 4 s, held from 4.5 to 6 s), 1 world."""
    from decplm.sim.plm_env import PLMEnv, PLMEnvConfig
    from decplm.sim.scripted import ScriptedPinchLift

    scene_path = write_scene_usd(tmp_path / "crate.usda", SceneConfig(payload=str(mesh_dir / "crate.ply"), robot_count=2, mass=2.0, mesh=FAST))
    scene = read_scene(scene_path)
    np.testing.assert_allclose(np.abs(scene.pl_T_cf[:, 1, 3]), 0.25, atol=1e-6)  # on the ±y faces
    env = PLMEnv(scene_path, PLMEnvConfig(world_count=1, device="cpu", phase=2, randomize=False, observation_noise=False))
    stage = Usd.Stage.Open(str(scene_path))
    colliders = [p for p in stage.Traverse() if p.HasAPI(UsdPhysics.CollisionAPI) and "/payload/" in str(p.GetPath())]
    assert len(colliders) > 1 and env.scene.payload_shapes.shape == (1, len(colliders))  # the parts, not the visual mesh
    controller = ScriptedPinchLift(env)
    rest = env.payload_poses.numpy()[:, 2].copy()
    heights, forces = [], []

    def record(e):
        heights.append(e.payload_poses.numpy()[:, 2] - rest)
        forces.append(e.pad_normal_force.numpy().copy())

    controller.run(6.0, record)
    held = np.array(heights)[int(4.5 / env.config.control_dt) :]
    assert held.min() > 0.10, f"lowest height while holding: {held.min():.3f} m"
    assert np.array(forces)[int(4.5 / env.config.control_dt) :].min() > 5.0
    assert env.unstable_world_count == 0


def test_bad_mesh_files_fail_with_one_line_errors(tmp_path):
    (tmp_path / "garbage.ply").write_bytes(b"\x00\x01 not a ply file")
    open_tube = trimesh.creation.cylinder(radius=0.3, height=0.6, sections=32)
    open_tube.update_faces(np.abs(open_tube.face_normals[:, 2]) < 0.5)  # no caps: two 32-edge holes
    open_tube.export(tmp_path / "tube.obj")
    (tmp_path / "flat.obj").write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nv 3 0 0\nf 1 2 3\nf 2 3 4\n")  # collinear: no area
    (tmp_path / "points.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    cases = [
        ("missing.obj", "does not exist"),
        ("garbage.ply", r"cannot read .*garbage.ply as a mesh"),
        ("tube.obj", r"is an open mesh \(64 edges border a hole"),
        ("flat.obj", "has no usable faces: every triangle is degenerate"),
        ("points.obj", "has no faces"),
    ]
    for name, message in cases:
        with pytest.raises(MeshFormatError, match=message) as error:
            read_mesh_payload(tmp_path / name, 2.0)
        assert "\n" not in str(error.value)
    with pytest.raises(DecplmError, match="has no mass of its own: give its mass in kg"):
        read_mesh_payload(tmp_path / "tube.obj", None)
    with pytest.raises(DecplmError, match="unknown mesh unit 'furlong'"):
        MeshPayloadConfig(unit="furlong")


def test_meshes_with_no_force_closure_set_are_refused_saying_why(tmp_path):
    # A 24-sided prism of 0.3 m radius: faces 7.8 cm wide, 15 deg apart; the pad needs 9 cm flat (one height tried).
    trimesh.creation.cylinder(radius=0.3, height=0.9, sections=24).export(tmp_path / "prism.obj")
    with pytest.raises(DecplmError, match="no flat patch wide enough for a pad on this payload at 0.40 m"):
        build_scene_stage(SceneConfig(payload=str(tmp_path / "prism.obj"), robot_count=3, mass=3.0, contact_height=0.4))
    # 60 kg is more than two pads squeezing 300 N each can hold by friction; four can.
    trimesh.creation.box(extents=(1.0, 1.5, 0.7)).export(tmp_path / "crate.obj")
    with pytest.raises(ForceClosureError, match="2 robots cannot hold this payload .*too few robots"):
        build_scene_stage(SceneConfig(payload=str(tmp_path / "crate.obj"), robot_count=2, mass=60.0))
    build_scene_stage(SceneConfig(payload=str(tmp_path / "crate.obj"), robot_count=4, mass=60.0))
    with pytest.raises(DecplmError, match="give its mass in kg"):
        build_scene_stage(SceneConfig(payload=str(tmp_path / "crate.obj"), robot_count=4))


def test_cli_authors_a_mesh_payload_and_a_scene_on_a_mesh(decplm_cli, mesh_dir, tmp_path):
    out = tmp_path / "box.usda"
    result = decplm_cli("author", "payload", "--mesh", mesh_dir / "box.obj", "--mass", "2", "-o", out)
    assert result.returncode == 0, result.stderr
    assert "mesh, 2 kg, 0.50 x 0.40 x 0.70 m, 1 collision shape" in result.stdout
    assert read_payload_usd(out).mass == 2.0
    result = decplm_cli("author", "payload", "--mesh", mesh_dir / "barrel.stl", "--mass", "3", "--units", "mm",
                        "--up", "y", "-o", tmp_path / "barrel.usda")
    assert result.returncode == 0 and "0.60 x 0.60 x 0.90 m" in result.stdout, result.stderr
    scene = tmp_path / "scene.usda"
    result = decplm_cli("author", "scene", "--payload", mesh_dir / "box.obj", "--robots", "2", "--mass", "2", "-o", scene)
    assert result.returncode == 0, result.stderr
    assert read_scene(scene).payload_kind == "mesh"
    result = decplm_cli("author", "scene", "--payload", mesh_dir / "box.obj", "--robots", "2", "-o", scene)
    assert result.returncode == 2 and result.stderr.count("\n") == 1 and "give its mass in kg (--mass)" in result.stderr
    (tmp_path / "bad.stl").write_text("solid nothing\nendsolid nothing\n")
    result = decplm_cli("author", "payload", "--mesh", tmp_path / "bad.stl", "--mass", "2", "-o", out)
    assert result.returncode == 2 and result.stderr.count("\n") == 1 and "has no faces" in result.stderr


def test_evaluation_and_training_take_a_mesh_payload(mesh_dir, tmp_path):
    from decplm.sim.evaluation import EvaluationConfig, resolve_scene
    from decplm.train.plm import PLMTrainingConfig
    from decplm.train.plm_task import training_scene_config
    from decplm.usd.scene import resolve_payload

    scene = resolve_scene(EvaluationConfig(payload=str(mesh_dir / "box.obj"), robot_count=2, mass=2.5), tmp_path)
    assert scene.payload == "box.obj" and scene.mass == 2.5 and read_scene(scene.path).payload_kind == "mesh"
    with pytest.raises(DecplmError, match="give its mass in kg"):
        resolve_scene(EvaluationConfig(payload=str(mesh_dir / "box.obj"), robot_count=2), tmp_path)
    config = PLMTrainingConfig(training_payload=str(mesh_dir / "crate.ply"), training_payload_mass=2.0)
    payload = resolve_payload(training_scene_config(2, config.training_payload, config.training_payload_mass))
    assert payload.kind == "mesh" and payload.mass == 2.0 and len(payload.shapes) > 1
    with pytest.raises(DecplmError, match=r"training_payload must be one of .*\.obj"):
        PLMTrainingConfig(training_payload="crate.txt")


def test_a_gltf_scene_is_one_payload_with_its_node_transforms_and_y_up(tmp_path):
    """Two 0.2 x 0.35 x 0.4 m blocks (y up) placed 0.4 m apart by their nodes: one payload of two parts."""
    scene = trimesh.Scene()
    block = trimesh.creation.box(extents=(0.2, 0.4, 0.35))  # 0.4 m along y: its height once y is up
    for name, x in (("left", -0.2), ("right", 0.2)):
        placed = np.eye(4)
        placed[0, 3] = x
        scene.add_geometry(block, node_name=name, transform=placed)
    scene.export(tmp_path / "blocks.glb")
    payload = read_mesh_payload(tmp_path / "blocks.glb", 2.0, replace(FAST, up_axis="+y"))
    assert len(payload.shapes) == 2
    np.testing.assert_allclose(payload.bounds, [[-0.3, -0.175, -0.2], [0.3, 0.175, 0.2]], atol=1e-3)
    assert payload.solid.volume == pytest.approx(2 * 0.2 * 0.4 * 0.35, rel=1e-6)
    np.testing.assert_allclose(payload.mass_properties()[0], 0.0, atol=1e-6)


def test_a_sweep_runs_mesh_files_in_its_ood_part_and_resumes(mesh_dir, tmp_path):
    from decplm.cli import build_parser
    from decplm.sim.sweep import SweepConfig, check_ood_files, pending_jobs, read_rows, run_sweep
    from tests.helpers import StillPolicy

    box = str(mesh_dir / "box.obj")
    args = build_parser().parse_args(["sweep", "--out", "x", "--ood-payload", f"{box}:2:2.5", "--ood-payload", "crate.usda:3"])
    assert args.ood_files == [(box, 2, 2.5), ("crate.usda", 3, None)]
    with pytest.raises(DecplmError, match="has no mass of its own: give one"):
        SweepConfig(ood_files=((box, 2, None),))
    with pytest.raises(DecplmError, match="neither USD nor a mesh"):
        SweepConfig(ood_files=(("crate.txt", 2, 1.0),))
    config = SweepConfig(policies=(("still", "still"),), parts=("ood",), ood_payloads=(), ood_files=((box, 2, 2.5),),
                         episodes=1, world_count=1, device="cpu", episode_length=0.3)
    check_ood_files(config)
    csv_path = run_sweep(config, tmp_path, lambda name, spec: StillPolicy())
    rows = read_rows(csv_path)
    assert [(r["part"], r["payload"], r["robots"], r["mass"]) for r in rows] == [("ood", box, 2, 2.5)]
    assert pending_jobs(config, csv_path) == []
    heavy = SweepConfig(policies=config.policies, parts=("ood",), ood_payloads=(), ood_files=((box, 2, 60.0),))
    with pytest.raises(DecplmError, match=r"sweep: .*box.obj with 2 robots cannot be set up: .*too few robots"):
        check_ood_files(heavy)
