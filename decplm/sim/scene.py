"""Load an authored scene USD into a Newton model with ``world_count`` independent copies and a MuJoCo-Warp solver.

The scene file is imported once into a template builder, replicated ``world_count`` times (worlds never touch
each other), a ground plane is added to the global world, and the model is finalized on ``cpu`` or ``cuda``.
Index arrays shaped ``(world, robot, ...)`` locate each robot's bodies, joints and shapes in Newton's flat arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from decplm.errors import DecplmError, UsdFormatError
from decplm.overrides import json_option
from decplm.usd.robot import JOINT_NAMES, LEG_NAMES
from decplm.usd.scene import SceneDescription, read_scene


@dataclass(frozen=True)
class SolverConfig:
    """MuJoCo-Warp settings. The friction-pinch choices follow Newton's grasp recipe (facts/newton.md §3.1)."""

    physics_dt: float = 0.005
    """Physics step [s] (200 Hz). The control step stays 0.02 s: the env takes ``0.02 / physics_dt`` substeps
    (:func:`control_substeps`). A coarser step is not free: at 0.01 s the step costs about half (CPU, 16 worlds:
    16.0 against 29.2 ms standing, 45.7 against 78.8 ms carrying), but the shipped team, trained at 200 Hz, drops
    7 of 64 boxes against 1 and falls in 5 episodes against none (2 robots, CPU, seed 0), and the IK reference
    holds fewer boxes lifted (13 of 16 worlds against 15)."""
    cone: str = "elliptic"
    """Friction cone; elliptic holds a pinch without the slip the pyramidal cone shows (facts §6)."""
    impratio: float = 10.0
    """Frictional-to-normal impedance ratio; high values make static friction stiff (no creep under a pinch). 10
    holds the pinch as 100 does (the scripted lift holds; the shipped team's protocol figures stay within their
    noise) and needs fewer solver iterations under noisy arm actions: the high-level trainer runs 1.28x faster
    (NVIDIA H200, ``benchmarks/results/grasp_h200.md``, ``learning_h200.md``). Below 10 a heavy pinch creeps (the
    15 kg box with 6 robots drops more at 5 and 2). ``--solver '{"impratio": 100}'`` reproduces results measured
    before 401f9b9."""
    iterations: int = 20
    """Main solver iterations a substep. 20 is converged for the pinch (a held box's solve takes about 5; only the
    squeeze and the lift reach 20); with 12 or fewer the squeeze's solves are cut short, a pad loses contact for a
    moment and the pads press harder (105 N at 10). MuJoCo-Warp loops a batch's solve until its last world
    converges, so a GPU step pays its worst world's iterations: a lower cap bounds that, at the price above."""
    ls_iterations: int = 50
    """Line-search iterations (20 ran out with two robots standing; Newton's grasp examples use 100)."""
    tolerance: float | None = None
    """Solver convergence tolerance (None: Newton's default, 1e-6); a world stops iterating below it. With 1e-5
    the scripted lift rose the same 14.6 cm with 4.1 iterations per solve instead of 4.2, and 15 instead of 20 at
    the worst (which is what a GPU step pays; see ``iterations``)."""
    ls_tolerance: float | None = None
    """Line-search tolerance (None: Newton's default, 0.01)."""
    jacobian: str | None = None
    """Constraint Jacobian layout, "dense" or "sparse" (None: Newton's default, "auto", which gives sparse for the
    2-robot scene's 54 degrees of freedom). A GPU speed knob, not a change of the physics; measure it with
    ``decplm bench env --solver '{"jacobian": "dense"}'`` against the default."""
    algorithm: str | None = None
    """Constraint solver, "newton" or "cg" (None: Newton's default, "newton"). Newton's method factorizes each
    world's Hessian every iteration and converges in few; conjugate gradient's iterations are cheaper but it needs
    far more: carrying the box (``decplm bench env``, CPU, 16 worlds) it iterates 79 times a substep at a limit of
    100 (the worst world at the limit) against Newton's 6.3, and the step takes 2.3x as long."""
    integrator: str = "implicitfast"
    """Integrator; implicitfast treats joint damping implicitly, stable with stiff PD."""
    enable_multiccd: bool = True
    """Several contacts per pair (a flat pad on a face needs more than one or the payload pivots)."""
    njmax: int | None = None
    """Constraint rows per world (capacity); None sizes it to the scene (:func:`contact_capacities`)."""
    nconmax: int | None = None
    """Contacts per world (capacity); None sizes it to the scene (:func:`contact_capacities`)."""
    print_iteration_limits: bool = False
    """Print MuJoCo-Warp's "iterations limit reached" warnings. Off: reaching ``iterations`` or
    ``ls_iterations`` is a budget, not a fault (the solver keeps its last iterate and still sets the world's bit in
    its overflow flags), and printed it is one line per world and substep from the device's threads: thousands
    of lines per step at GPU world counts. Contact and constraint-capacity overflows are always printed."""
    ground_friction: float = 0.8
    """Ground friction [-] (MuJoCo takes the pair's larger value)."""

    def __post_init__(self) -> None:
        choices = {
            "cone": ("elliptic", "pyramidal"),
            "algorithm": (None, "newton", "cg"),
            "jacobian": (None, "auto", "dense", "sparse"),
            "integrator": ("euler", "implicit", "implicitfast", "rk4", "discrete"),
        }
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                named = ", ".join("None" if a is None else repr(a) for a in allowed)
                raise DecplmError(f"SolverConfig.{name} must be one of {named}, got {getattr(self, name)!r}")
        for name in ("iterations", "ls_iterations"):
            if getattr(self, name) < 1:
                raise DecplmError(f"SolverConfig.{name} must be at least 1, got {getattr(self, name)}")



def control_substeps(physics_dt: float, control_dt: float, substeps: int | None = None) -> int:
    """Physics substeps per control step: ``substeps`` checked, or (None) ``control_dt / physics_dt``.

    Raises:
        DecplmError: the physics step is not positive, does not divide the control step into an even number of
            substeps (a captured step swaps Newton's two states once a substep), or ``substeps × physics_dt`` is not
            the control step (the policies' rate would change with it).
    """
    if not (math.isfinite(physics_dt) and physics_dt > 0.0):
        raise DecplmError(f"SolverConfig.physics_dt must be a positive number of seconds, got {physics_dt}")
    derived = round(control_dt / physics_dt)
    divides = derived >= 2 and derived % 2 == 0 and math.isclose(derived * physics_dt, control_dt, rel_tol=1e-6)
    if not divides:
        raise DecplmError(f"physics_dt {physics_dt:g} s must divide the {control_dt:g} s control step into an even number of "
                          f"substeps (0.01, 0.005, 0.0025 s, ...): it makes {control_dt / physics_dt:g}")
    if substeps is not None and substeps != derived:
        raise DecplmError(f"substeps {substeps} x physics_dt {physics_dt:g} s is not the {control_dt:g} s control step: "
                          f"give substeps {derived}, or None to derive it")
    return derived


def solver_overrides(text: str | None) -> dict:
    """``--solver``'s JSON (``decplm bench env``, ``bench train``, ``eval plm``, ``sweep``): :class:`SolverConfig` fields to
    change, checked by name and by the JSON types each field's annotation takes (``{}`` for None or empty).

    Raises:
        DecplmError: ``text`` is not JSON, not an object of SolverConfig fields, or gives a field a value of
            another type.
    """
    import dataclasses

    # Each field's annotation (a string under postponed evaluation, e.g. "int | None") names the JSON types it takes.
    json_types = {"int": (int,), "float": (int, float), "str": (str,), "bool": (bool,), "None": (type(None),)}
    fields = {f.name: str(f.type) for f in dataclasses.fields(SolverConfig)}
    data = json_option(text, "--solver", "SolverConfig fields", list(fields))
    for key, value in data.items():
        names = [name.strip() for name in fields[key].split("|")]
        allowed = tuple(t for name in names for t in json_types[name])
        if not isinstance(value, allowed) or (isinstance(value, bool) and "bool" not in names):
            raise DecplmError(f"--solver {key} must be {fields[key]}, got {value!r}")
        if isinstance(value, int) and not isinstance(value, bool) and "int" not in names:
            data[key] = float(value)  # a float field given a whole number: 10 is 10.0, as the default's type
    return data


@dataclass
class LoadedScene:
    """A finalized Newton model of ``world_count`` copies of a scene, with its solver and index arrays."""

    model: object
    solver: object | None
    """The MuJoCo-Warp solver; None for a scene loaded ``with_solver=False`` (not for stepping)."""
    description: SceneDescription
    world_count: int
    robot_count: int
    solver_config: SolverConfig
    base_body: np.ndarray
    """(world, robot) body index of each robot's base."""
    pad_body: np.ndarray
    """(world, robot) body index of the link carrying the pad (arm_link6)."""
    payload_body: np.ndarray
    """(world,) body index of the payload."""
    joint_q_index: np.ndarray
    """(world, robot, 18) index into ``joint_q`` of each robot joint, in policy order."""
    joint_qd_index: np.ndarray
    """(world, robot, 18) index into ``joint_qd`` of each robot joint."""
    root_q_index: np.ndarray
    """(world, robot) start of each robot's free-joint coordinates (7: position, quaternion xyzw)."""
    payload_q_index: np.ndarray
    """(world,) start of the payload's free-joint coordinates."""
    pad_shape: np.ndarray
    """(world, robot) shape index of each pad."""
    foot_shape: np.ndarray
    """(world, robot, 4) shape index of each foot sphere, in FL, FR, RL, RR order."""
    payload_shapes: np.ndarray
    """(world, shapes_per_payload) shape indices of the payload's colliding shapes (not its visual mesh)."""
    timings: dict = field(default_factory=dict)

    def payload_roll_axis(self) -> tuple[float, float, float]:
        """The payload's own axis it may roll about without tilting, in its frame (a log's length; zero for none):
        :func:`payload_roll_axis` of its shapes (every world's payload is the same)."""
        shapes = self.payload_shapes[0]
        return payload_roll_axis(self.model.shape_type.numpy()[shapes], self.model.shape_transform.numpy()[shapes][:, 3:7])


def payload_roll_axis(shape_types, shape_rotations) -> tuple[float, float, float]:
    """The axis, in the payload's frame, about which it may turn without tilting: a payload of one cylinder or
    capsule whose axis lies horizontal at rest (the log) looks the same rolled about it. Zero for anything else (a
    box, the couch, a barrel standing up: turning about a vertical axis changes no tilt anyway).

    Args:
        shape_types: the payload's shapes' ``newton.GeoType`` values.
        shape_rotations: ``(shape, 4)`` their rotations in the payload's frame (x, y, z, w; Newton's cylinders
            and capsules run along their own z).
    """
    import newton
    from scipy.spatial.transform import Rotation

    types = [int(t) for t in shape_types]
    if len(types) != 1 or types[0] not in (int(newton.GeoType.CYLINDER), int(newton.GeoType.CAPSULE)):
        return (0.0, 0.0, 0.0)
    axis = Rotation.from_quat(np.asarray(shape_rotations, dtype=float).reshape(-1, 4)[0]).apply([0.0, 0.0, 1.0])
    if abs(axis[2]) > 0.5:  # standing up
        return (0.0, 0.0, 0.0)
    return tuple(float(v) for v in axis)


def _index_by_label(labels: list[str], per_world: int, world_count: int, wanted: list[str], what: str) -> np.ndarray:
    local = {label: i for i, label in enumerate(labels[:per_world])}
    missing = [w for w in wanted if w not in local]
    if missing:
        raise UsdFormatError(f"scene is missing {what} {missing[0]!r}")
    base = np.array([local[w] for w in wanted])
    return (np.arange(world_count)[:, None] * per_world + base[None, :]).astype(np.int32)


def import_usd_template(path: str | Path):
    """One world's ``newton.ModelBuilder`` from a decplm USD file (robot or scene): joint initial states read
    from ``state:angular:physics:position``, self-collisions off, a 1 cm contact-detection gap."""
    import newton
    from newton._src.usd.schemas import SchemaResolverNewton, SchemaResolverPhysx

    template = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(template)
    template.rigid_gap = 0.01  # detection gap [m]: small, to keep contact buffers small
    template.add_usd(
        str(path),
        schema_resolvers=[SchemaResolverNewton(), SchemaResolverPhysx()],
        enable_self_collisions=False,
        collapse_fixed_joints=False,
    )
    return template


def contact_capacities(robot_count: int, payload_shape_count: int) -> tuple[int, int]:
    """``(njmax, nconmax)`` per world for a scene of ``robot_count`` robots and a payload of that many shapes.

    Measured with the box payload (CPU, 8 worlds, 350 control steps of the scripted pinch-lift, and of random
    actions three times the action range): at most ~25 constraint rows and ~17 contacts per robot (2 robots: 58
    rows; 4: 105; 10: 247 rows and 167 contacts). The capacities leave about twice that. A fixed 150 contacts
    overflowed with 10 robots (MuJoCo-Warp then drops contacts); a fixed 600 rows made the solver's per-row kernels
    launch over ten times the rows a 2-robot world uses.
    """
    return 32 + 48 * robot_count + 12 * payload_shape_count, 16 + 32 * robot_count + 8 * payload_shape_count


def replicate_worlds(template, world_count: int, device: str | None, solver_config: SolverConfig, with_solver: bool = True):
    """``world_count`` copies of ``template`` (worlds that never touch), a global ground plane, the finalized
    model and its MuJoCo-Warp solver (None without ``with_solver``). Returns ``(model, solver, timings)``."""
    import time

    import newton
    import warp as wp

    from decplm.sim import kernel_archive

    kernel_archive.install(device if device is not None else wp.get_device())  # before the first kernel compiles
    timings = {}
    start = time.perf_counter()
    builder = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(builder)
    builder.replicate(template, copy_count=world_count)
    builder.add_ground_plane(cfg=newton.ModelBuilder.ShapeConfig(mu=solver_config.ground_friction))
    model = builder.finalize(device=device)
    timings["finalize_s"] = time.perf_counter() - start
    if not with_solver:
        return model, None, timings
    start = time.perf_counter()
    s = solver_config
    solver = newton.solvers.SolverMuJoCo(
        model, cone=s.cone, impratio=s.impratio, iterations=s.iterations, ls_iterations=s.ls_iterations,
        integrator=s.integrator, enable_multiccd=s.enable_multiccd, njmax=s.njmax, nconmax=s.nconmax,
        tolerance=s.tolerance, ls_tolerance=s.ls_tolerance, jacobian=s.jacobian, solver=s.algorithm,
    )
    if solver.mjw_model is not None and not s.print_iteration_limits:
        import mujoco_warp

        quiet = mujoco_warp.OverflowType.ITERATIONS | mujoco_warp.OverflowType.LS_ITERATIONS
        solver.mjw_model.opt.warn_overflow = int(solver.mjw_model.opt.warn_overflow) & ~int(quiet)
    timings["solver_s"] = time.perf_counter() - start
    return model, solver, timings


def load_scene(
    scene: str | Path,
    world_count: int = 1,
    device: str | None = None,
    solver_config: SolverConfig = SolverConfig(),
    with_solver: bool = True,
) -> LoadedScene:
    """Import a scene USD into Newton with ``world_count`` worlds, ground plane and MuJoCo-Warp solver.

    Args:
        scene: path of a scene written by ``decplm author scene``.
        world_count: number of independent copies.
        device: Warp device (``cpu``, ``cuda``, ``cuda:N``); default: Warp's preferred device.
        solver_config: MuJoCo-Warp settings.
        with_solver: False leaves the solver out (``solver`` None): a scene to inspect, collide or draw, not to
            step; building MuJoCo-Warp's model is about half of loading a 10-robot scene on a CPU.

    Raises:
        UsdFormatError: the file is not a decplm scene.
        DecplmError: world_count < 1.
    """
    import time

    if world_count < 1:
        raise DecplmError(f"world_count must be at least 1, got {world_count}")
    timings = {}
    start = time.perf_counter()
    description = read_scene(scene)
    template = import_usd_template(scene)
    timings["build_s"] = time.perf_counter() - start
    # The payload's colliding shapes: a mesh payload's visual mesh (decplm.usd.mesh_payload) is a shape that never collides.
    import newton

    collides = [bool(flags & int(newton.ShapeFlags.COLLIDE_SHAPES)) for flags in template.shape_flags]
    payload_shape_local = [
        label for label, collide in zip(template.shape_label, collides) if collide and label.startswith(description.payload_path + "/")
    ]
    if solver_config.njmax is None or solver_config.nconmax is None:
        payload_shape_count = len(payload_shape_local)
        njmax, nconmax = contact_capacities(len(description.robot_paths), payload_shape_count)
        solver_config = replace(solver_config, njmax=solver_config.njmax or njmax, nconmax=solver_config.nconmax or nconmax)
    model, solver, model_timings = replicate_worlds(template, world_count, device, solver_config, with_solver)
    timings.update(model_timings)

    robots = description.robot_paths
    bodies_per_world = template.body_count
    shapes_per_world = template.shape_count
    joints_per_world = template.joint_count
    body_labels = list(template.body_label)
    shape_labels = list(template.shape_label)
    joint_labels = list(template.joint_label)
    base_body = _index_by_label(body_labels, bodies_per_world, world_count, [f"{r}/base" for r in robots], "body")
    pad_body = _index_by_label(body_labels, bodies_per_world, world_count, [f"{r}/arm_link6" for r in robots], "body")
    payload_body = _index_by_label(body_labels, bodies_per_world, world_count, [description.payload_path], "body")[:, 0]
    pad_shape = _index_by_label(shape_labels, shapes_per_world, world_count, [f"{r}/arm_link6/pad" for r in robots], "shape")
    foot_shape = _index_by_label(
        shape_labels, shapes_per_world, world_count, [f"{r}/{leg}_calf/{leg}_foot" for r in robots for leg in LEG_NAMES], "shape"
    ).reshape(world_count, len(robots), 4)
    payload_shapes = _index_by_label(shape_labels, shapes_per_world, world_count, payload_shape_local, "shape")

    # Joint coordinates: the template's q/qd starts, offset per world by the template's coordinate counts.
    q_start = np.array(template.joint_q_start)
    qd_start = np.array(template.joint_qd_start)
    local_joint = {label: i for i, label in enumerate(joint_labels[:joints_per_world])}
    joint_ids = []
    for r in robots:
        ids = []
        for name in JOINT_NAMES:
            label = f"{r}/joints/{name}"
            if label not in local_joint:
                raise UsdFormatError(f"scene is missing joint {label!r}")
            ids.append(local_joint[label])
        joint_ids.append(ids)
    joint_ids = np.array(joint_ids)
    coords, dofs = template.joint_coord_count, template.joint_dof_count
    world = np.arange(world_count)[:, None, None]
    joint_q_index = (world * coords + q_start[joint_ids][None]).astype(np.int32)
    joint_qd_index = (world * dofs + qd_start[joint_ids][None]).astype(np.int32)
    # Free joints: the joint whose child is the robot's base / the payload.
    child = np.array(template.joint_child)
    base_local = base_body[0] - 0
    root_joint = np.array([int(np.flatnonzero(child == b)[0]) for b in base_local])
    payload_joint = int(np.flatnonzero(child == payload_body[0])[0])
    root_q_index = (np.arange(world_count)[:, None] * coords + q_start[root_joint][None]).astype(np.int32)
    payload_q_index = (np.arange(world_count) * coords + q_start[payload_joint]).astype(np.int32)
    if model.body_count != bodies_per_world * world_count or model.joint_coord_count != coords * world_count:
        raise DecplmError("unexpected model layout after replication (global bodies or joints present)")
    return LoadedScene(
        model=model, solver=solver, description=description, world_count=world_count, robot_count=len(robots),
        solver_config=solver_config, base_body=base_body, pad_body=pad_body, payload_body=payload_body,
        joint_q_index=joint_q_index, joint_qd_index=joint_qd_index, root_q_index=root_q_index,
        payload_q_index=payload_q_index, pad_shape=pad_shape, foot_shape=foot_shape, payload_shapes=payload_shapes,
        timings=timings,
    )


def default_device() -> str:
    """``cuda:0`` when Warp sees a GPU (and CUDA_VISIBLE_DEVICES does not hide it), else ``cpu``."""
    from decplm.sim.devices import resolve_device

    return resolve_device(None)
