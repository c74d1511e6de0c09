"""Replays: an evaluated episode as time-sampled USD, and a matplotlib snapshot of such a file.

:func:`write_replay_usd` writes one world's bodies as ``Xform`` prims whose ``translate`` and ``orient`` are
sampled once per control step (``timeCodesPerSecond`` = the control rate), each carrying its collision shapes
as visible gprims (``Cube``, ``Sphere``, ``Capsule``, ``Cylinder``, ``Cone``, ``Mesh``) with a display colour.
Nothing in it is decplm-specific: any USD viewer (usdview, Omniverse, Blender) plays it.

:func:`render_replay_png` reads such a file back with plain ``pxr`` calls and draws every gprim at one time
code, in a 3-D view and a top view: the picture shows what the file holds, not what the simulator held.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

ROBOT_COLOR = (0.25, 0.42, 0.75)
PAD_COLOR = (0.95, 0.55, 0.1)
PAYLOAD_COLOR = (0.6, 0.42, 0.25)
GROUND_COLOR = (0.8, 0.8, 0.8)


def _identifier(name: str) -> str:
    name = re.sub(r"[^A-Za-z0-9_]", "_", name)
    return name if name and not name[0].isdigit() else f"_{name}"


def write_replay_usd(
    path: str | Path,
    model,
    world_count: int,
    body_q: np.ndarray,
    dt: float,
    world: int = 0,
    metadata: dict | None = None,
) -> Path:
    """Write world ``world``'s bodies, animated, with their collision shapes as visible geometry.

    Args:
        path: output ``.usda`` / ``.usd`` file.
        model: the Newton model that produced the poses (``body_label``, ``shape_*`` arrays).
        world_count: worlds in the model (bodies are laid out world by world).
        body_q: ``(T, bodies_per_world, 7)`` poses of that world's bodies (position [m], quaternion xyzw) per frame.
        dt: seconds between frames [s].
        world: which world's shapes to write (``body_q`` must be that world's).
        metadata: written as ``customLayerData`` (e.g. the policy, payload and command).

    Returns:
        ``path``.
    """
    import newton
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    body_q = np.asarray(body_q, dtype=np.float64)
    frames, bodies_per_world = body_q.shape[:2]
    if model.body_count != bodies_per_world * world_count:
        raise ValueError(f"body_q has {bodies_per_world} bodies per world, the model {model.body_count // world_count}")
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(max(frames - 1, 0))
    stage.SetTimeCodesPerSecond(1.0 / dt)
    stage.SetFramesPerSecond(1.0 / dt)
    if metadata:
        stage.GetRootLayer().customLayerData = {str(k): str(v) for k, v in metadata.items()}
    root = UsdGeom.Xform.Define(stage, "/Replay")
    stage.SetDefaultPrim(root.GetPrim())
    ground = UsdGeom.Cube.Define(stage, "/Replay/ground")
    ground.CreateSizeAttr(1.0)
    ground.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, -0.005))
    ground.AddScaleOp().Set(Gf.Vec3f(6.0, 6.0, 0.01))
    ground.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(*GROUND_COLOR)]))

    labels = list(model.body_label)
    shape_body = model.shape_body.numpy()
    shape_type = model.shape_type.numpy()
    shape_scale = model.shape_scale.numpy()
    shape_transform = model.shape_transform.numpy()
    shape_labels = list(model.shape_label)
    first = world * bodies_per_world
    used: set[str] = set()
    geo = newton.GeoType
    for local in range(bodies_per_world):
        body = first + local
        parts = [_identifier(p) for p in labels[body].strip("/").split("/") if p][-2:]  # e.g. robot_0/base
        if parts and parts[0] == "World":
            parts = parts[1:]
        prim_path = "/Replay/" + "/".join(parts or [f"body_{local}"])
        while prim_path in used:
            prim_path += "_"
        used.add(prim_path)
        for depth in range(2, prim_path.count("/")):
            parent = "/".join(prim_path.split("/")[: depth + 1])
            if not stage.GetPrimAtPath(parent):
                UsdGeom.Scope.Define(stage, parent)  # a Scope has no transform: bodies keep world poses
        xform = UsdGeom.Xform.Define(stage, prim_path)
        translate = xform.AddTranslateOp()
        orient = xform.AddOrientOp(UsdGeom.XformOp.PrecisionDouble)
        for frame in range(frames):
            p, q = body_q[frame, local, :3], body_q[frame, local, 3:7]
            translate.Set(Gf.Vec3d(*p), frame)
            orient.Set(Gf.Quatd(float(q[3]), float(q[0]), float(q[1]), float(q[2])), frame)
        is_payload = "payload" in labels[body]
        for shape in np.flatnonzero(shape_body == body):
            kind = int(shape_type[shape])
            scale = shape_scale[shape].astype(float)
            name = _identifier(shape_labels[shape].split("/")[-1] or f"shape_{shape}")
            gprim_path = f"{prim_path}/{name}"
            color = PAYLOAD_COLOR if is_payload else (PAD_COLOR if name == "pad" else ROBOT_COLOR)
            extra_scale = None
            if kind == geo.BOX:
                gprim = UsdGeom.Cube.Define(stage, gprim_path)
                gprim.CreateSizeAttr(2.0)
                extra_scale = scale
            elif kind == geo.SPHERE:
                gprim = UsdGeom.Sphere.Define(stage, gprim_path)
                gprim.CreateRadiusAttr(float(scale[0]))
            elif kind == geo.ELLIPSOID:
                gprim = UsdGeom.Sphere.Define(stage, gprim_path)
                gprim.CreateRadiusAttr(1.0)
                extra_scale = scale
            elif kind in (geo.CAPSULE, geo.CYLINDER, geo.CONE):
                schema = {geo.CAPSULE: UsdGeom.Capsule, geo.CYLINDER: UsdGeom.Cylinder, geo.CONE: UsdGeom.Cone}[kind]
                gprim = schema.Define(stage, gprim_path)
                gprim.CreateRadiusAttr(float(scale[0]))
                gprim.CreateHeightAttr(float(2.0 * scale[1]))  # Newton: (radius, half height), along z
                gprim.CreateAxisAttr(UsdGeom.Tokens.z)
            elif kind in (geo.MESH, geo.CONVEX_MESH):
                source = model.shape_source[shape]
                if source is None:
                    continue
                gprim = UsdGeom.Mesh.Define(stage, gprim_path)
                points = np.asarray(source.vertices, dtype=float) * scale
                indices = np.asarray(source.indices, dtype=int).ravel()
                gprim.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, v)) for v in points]))
                gprim.CreateFaceVertexCountsAttr(Vt.IntArray([3] * (len(indices) // 3)))
                gprim.CreateFaceVertexIndicesAttr(Vt.IntArray([int(i) for i in indices]))
            else:
                continue  # planes, height fields, Gaussians: not part of a body's replay
            local_pose = shape_transform[shape].astype(float)
            gprim.AddTranslateOp().Set(Gf.Vec3d(*local_pose[:3]))
            q = local_pose[3:7]
            gprim.AddOrientOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Quatd(float(q[3]), float(q[0]), float(q[1]), float(q[2])))
            if extra_scale is not None:
                gprim.AddScaleOp().Set(Gf.Vec3f(*map(float, extra_scale)))
            gprim.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(*color)]))
            gprim.GetPrim().CreateAttribute("decplm:shapeIndex", Sdf.ValueTypeNames.Int).Set(int(shape))
    stage.GetRootLayer().Save()
    return path


# ----------------------------------------------------------------------------------------------------
# snapshot
# ----------------------------------------------------------------------------------------------------


def _gprim_mesh(prim):
    """A trimesh of a gprim in its own frame, or None for types that are not drawn."""
    import trimesh
    from pxr import UsdGeom

    if prim.IsA(UsdGeom.Cube):
        size = float(UsdGeom.Cube(prim).GetSizeAttr().Get() or 2.0)
        return trimesh.creation.box(extents=(size, size, size))
    if prim.IsA(UsdGeom.Sphere):
        return trimesh.creation.icosphere(subdivisions=1, radius=float(UsdGeom.Sphere(prim).GetRadiusAttr().Get()))
    axis_turn = {"X": trimesh.transformations.rotation_matrix(np.pi / 2, (0, 1, 0)),
                 "Y": trimesh.transformations.rotation_matrix(-np.pi / 2, (1, 0, 0)), "Z": np.eye(4)}
    for schema, make in ((UsdGeom.Capsule, "capsule"), (UsdGeom.Cylinder, "cylinder"), (UsdGeom.Cone, "cone")):
        if prim.IsA(schema):
            g = schema(prim)
            radius, height = float(g.GetRadiusAttr().Get()), float(g.GetHeightAttr().Get())
            axis = str(g.GetAxisAttr().Get() or "Z")
            if make == "capsule":
                mesh = trimesh.creation.capsule(height=height, radius=radius, count=[8, 8])
            elif make == "cylinder":
                mesh = trimesh.creation.cylinder(radius=radius, height=height, sections=12)
            else:
                mesh = trimesh.creation.cone(radius=radius, height=height, sections=12)
                mesh.apply_translation((0.0, 0.0, -height / 2))
            return mesh.apply_transform(axis_turn[axis])
    if prim.IsA(UsdGeom.Mesh):
        g = UsdGeom.Mesh(prim)
        points = np.array(g.GetPointsAttr().Get(), dtype=float)
        counts = np.array(g.GetFaceVertexCountsAttr().Get())
        indices = np.array(g.GetFaceVertexIndicesAttr().Get())
        faces, start = [], 0
        for count in counts:
            faces += [(indices[start], indices[start + k], indices[start + k + 1]) for k in range(1, count - 1)]
            start += count
        return trimesh.Trimesh(points, np.array(faces), process=False)
    return None


def replay_triangles(path: str | Path, time_code: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """All gprims of a USD file as world-space triangles at ``time_code`` (default: the last).

    Returns:
        ``(F, 3, 3)`` triangle corners [m] and ``(F, 3)`` RGB colours.
    """
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))
    if time_code is None:
        time_code = stage.GetEndTimeCode()
    cache = UsdGeom.XformCache(Usd.TimeCode(time_code))
    triangles, colors = [], []
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Gprim):
            continue
        mesh = _gprim_mesh(prim)
        if mesh is None:
            continue
        world = np.array(cache.GetLocalToWorldTransform(prim)).T  # USD: row vectors, translation in the last row
        corners = mesh.vertices[mesh.faces] @ world[:3, :3].T + world[:3, 3]
        color_attr = UsdGeom.Gprim(prim).GetDisplayColorAttr().Get()
        color = np.array(color_attr[0]) if color_attr else np.array(ROBOT_COLOR)
        triangles.append(corners)
        colors.append(np.broadcast_to(color, (len(corners), 3)))
    return np.concatenate(triangles), np.concatenate(colors)


def render_replay_png(path: str | Path, png_path: str | Path, time_code: float | None = None, title: str | None = None) -> Path:
    """Draw a replay USD at ``time_code`` (default: the last frame): a 3-D view and a top view."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection
    from pxr import Usd

    stage = Usd.Stage.Open(str(path))
    code = stage.GetEndTimeCode() if time_code is None else time_code
    triangles, colors = replay_triangles(path, code)
    is_ground = np.all(np.isclose(colors, GROUND_COLOR), axis=1)
    body_triangles, body_colors = triangles[~is_ground], colors[~is_ground]
    lo, hi = body_triangles.reshape(-1, 3).min(axis=0), body_triangles.reshape(-1, 3).max(axis=0)
    centre, half = (lo + hi) / 2, (hi - lo).max() / 2 + 0.1
    # Light from above-front: shade by the face normal so the shapes read as solids.
    normals = np.cross(body_triangles[:, 1] - body_triangles[:, 0], body_triangles[:, 2] - body_triangles[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    shade = 0.55 + 0.45 * np.abs(normals @ np.array([0.3, -0.4, 0.87]))
    face_colors = np.clip(body_colors * shade[:, None], 0, 1)

    figure = plt.figure(figsize=(11, 5))
    ax = figure.add_subplot(1, 2, 1, projection="3d")
    ax.add_collection3d(Poly3DCollection(body_triangles, facecolors=face_colors, edgecolors="none"))
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    z_top = max(hi[2] + 0.1, 0.5)
    ax.set_zlim(0.0, z_top)
    ax.set_box_aspect((1, 1, z_top / (2 * half)))
    ax.view_init(elev=25, azim=-60)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    top = figure.add_subplot(1, 2, 2)
    order = np.argsort(body_triangles[:, :, 2].mean(axis=1))  # draw low faces first
    from matplotlib.collections import PolyCollection

    top.add_collection(PolyCollection(body_triangles[order][:, :, :2], facecolors=face_colors[order], edgecolors="none"))
    top.set_xlim(centre[0] - half, centre[0] + half)
    top.set_ylim(centre[1] - half, centre[1] + half)
    top.set_aspect("equal")
    top.set_xlabel("x [m]")
    top.set_ylabel("y [m]")
    top.set_title("top view")
    seconds = float(code) / stage.GetTimeCodesPerSecond()
    figure.suptitle((title + "  " if title else "") + f"t = {seconds:.2f} s")
    figure.tight_layout()
    png_path = Path(png_path)
    png_path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(png_path, dpi=110)
    plt.close(figure)
    return png_path


def write_replay_from_result(path: str | Path, result, metadata: dict | None = None) -> Path:
    """:func:`write_replay_usd` for an :class:`decplm.sim.evaluation.EvaluationResult` recorded with a replay."""
    if result.replay_body_q is None or result.env is None:
        raise ValueError("the evaluation was run without record_replay=True")
    return write_replay_usd(path, result.env.model, result.env.world_count, result.replay_body_q, result.control_dt, metadata=metadata)


def write_result_replay(result, path: str | Path, title: str) -> tuple[Path, Path]:
    """The first episode of an evaluation recorded with a replay as time-sampled USD at ``path`` (its policy, payload,
    team, mass and last command as metadata), and a PNG snapshot beside it at the middle of the move window (9 s; the
    last frame of a shorter episode). Returns ``(usd, png)``."""
    summary = result.summary
    command = result.traces.command[0, -1] if result.traces.alive[0].any() else None
    metadata = {"policy": summary["policy"], "payload": summary["payload"], "robots": summary["robots"], "mass": summary["mass"],
                "command": None if command is None else [round(float(c), 3) for c in command]}
    usd = write_replay_from_result(path, result, metadata)
    time_code = min(len(result.replay_body_q) - 1, int(round(9.0 / result.control_dt)))
    png = render_replay_png(usd, Path(path).with_suffix(".png"), time_code=time_code, title=title)
    return usd, png


def plot_episode(traces, episode: int, png_path: str | Path, title: str | None = None) -> Path:
    """Commanded vs actual payload height, planar velocity and yaw rate, and pad normal forces, for one
    recorded episode (:class:`decplm.evaluation_metrics.EpisodeTraces`), the samples while it ran."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from decplm import evaluation_metrics as metrics

    alive = traces.alive[episode]
    t = traces.time[alive]
    command = traces.command[episode][alive]
    height = metrics.payload_heights(traces)[episode][alive]
    yaw = metrics.yaw_of_quaternions(traces.payload_rotation[episode][alive])
    velocity = metrics.heading_frame_planar_velocity(traces.payload_linear_velocity[episode][alive], yaw)
    figure, axes = plt.subplots(1, 4, figsize=(16, 3.4))
    panels = (
        ("payload height [m]", [(height, "h"), (command[:, 3], "h command")]),
        ("payload velocity, heading frame [m/s]", [(velocity[:, 0], "v_x"), (command[:, 0], "v_x command"),
                                                    (velocity[:, 1], "v_y"), (command[:, 1], "v_y command")]),
        ("yaw rate [rad/s]", [(traces.payload_angular_velocity[episode][alive][:, 2], "w_z"), (command[:, 2], "w_z command")]),
        ("pad normal force [N]", [(traces.normal_force[episode][alive][:, r], f"robot {r}") for r in range(traces.robot_count)]),
    )
    for ax, (label, curves) in zip(axes, panels):
        paired = any("command" in name for _, name in curves)
        for k, (values, name) in enumerate(curves):
            # A command is drawn dashed in its signal's colour.
            ax.plot(t, values, "--" if "command" in name else "-", color=f"C{k // 2 if paired else k}", label=name, linewidth=1.2)
        ax.set_title(label, fontsize=10)
        ax.set_xlabel("episode time [s]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    if title:
        figure.suptitle(title)
    figure.tight_layout()
    png_path = Path(png_path)
    png_path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(png_path, dpi=100)
    plt.close(figure)
    return png_path
