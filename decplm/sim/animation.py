"""An evaluated episode as an animated GIF (or MP4): the team carrying, from a 3/4 view and from above, at real time.

The animation is drawn from the same recorded trajectory as the time-sampled USD replay (:mod:`decplm.sim.replay`):
world 0's body poses at every control step of its first episode, with the time, the active command, the target
payload pose and the pads' contact points and normal forces beside them (:class:`RecordedEpisode`). Each body is
drawn as its collision shapes (boxes, spheres, capsules, cylinders, cones, meshes: the shapes the physics touches),
in the replay's colours: robots blue, pads orange, the payload brown; the target payload pose is the payload's
outline as a green wireframe.

Frames are sampled from the control steps at a whole number of steps each (12.5 frames a second at the 50 Hz
control rate: one frame every 4 steps), and every frame is shown for exactly that long, so the file plays at the
episode's real time: its duration is the episode's, rounded up to a whole frame. The left panel follows the payload
in a perspective 3/4 view over a 0.5 m ground grid; the right one is a fixed top view of the whole episode with the
payload's path (solid) and its target's (dashed) so far, each pad's contact point filled while it presses.

Everything runs on the CPU with matplotlib and pillow. The still parts (axes, ticks, legend) are drawn once and each
frame draws only what moves over them (blitting: ``FuncAnimation.save`` draws every frame twice, from scratch, and
took 2.5 times as long); pillow writes the GIF, each frame in its own 256 colours. An ``.mp4`` pipes the same frames
into ``ffmpeg`` (the binary matplotlib's ``FFMpegWriter`` finds), so it needs ffmpeg on the ``PATH``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.animation import FFMpegWriter

from decplm.errors import DecplmError
from decplm.sim.replay import PAD_COLOR, PAYLOAD_COLOR, ROBOT_COLOR

ANIMATION_SUFFIXES = (".gif", ".mp4")
TARGET_COLOR = (0.1, 0.6, 0.25)
LIGHT_DIRECTION = np.array([0.3, -0.4, 0.87]) / np.linalg.norm([0.3, -0.4, 0.87])
"""Unit vector toward the light: faces are shaded by how squarely they face it (as :func:`decplm.sim.replay.render_replay_png`)."""
CONTACT_FORCE_THRESHOLD = 1.0
"""Pad normal force [N] above which a pad counts as pressing (the env's ``contact_force_threshold``)."""
MAX_MESH_FACES = 400
"""A mesh shape with more triangles than this is drawn as a convex hull of no more (a frame draws every triangle): its
own hull, or the hull of an even share of its vertices where that has more."""
GROUND_GRID = 0.5
"""Spacing [m] of the 3/4 view's ground grid."""


def check_animation_path(path: str | Path) -> Path:
    """``path`` if an animation can be written there: a ``.gif``, or an ``.mp4`` with ffmpeg installed.

    Raises:
        DecplmError: another suffix, or an ``.mp4`` without ffmpeg.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in ANIMATION_SUFFIXES:
        raise DecplmError(f"an animation is written as .gif or .mp4, got {str(path)!r}")
    if suffix == ".mp4" and not FFMpegWriter.isAvailable():
        raise DecplmError(f"writing {path} needs ffmpeg on the PATH (not found); install it or write a .gif")
    return path


@dataclass(frozen=True)
class RecordedEpisode:
    """One world's episode as recorded for replays, one sample per control step from t = 0.

    ``T`` samples (the start and every control step the episode ran), ``B`` bodies of the world, ``R`` robots.
    """

    body_q: np.ndarray
    """``(T, B, 7)`` body poses: position [m], quaternion xyzw."""
    time: np.ndarray
    """``(T,)`` episode time [s]."""
    command: np.ndarray
    """``(T, 4)`` active command: v_x [m/s], v_y [m/s] (the payload's heading frame), w_z [rad/s], h [m]."""
    target_pose: np.ndarray
    """``(T, 7)`` target payload pose: position [m], quaternion xyzw."""
    pad_position: np.ndarray
    """``(T, R, 3)`` each pad's contact point [m]."""
    pad_force: np.ndarray
    """``(T, R)`` each pad's normal force on the payload [N]."""
    payload_body: int
    """Index of the payload among the ``B`` bodies."""
    rest_height: float
    """The payload's root height at rest [m] (the command's h is a lift above it)."""
    control_dt: float
    """Seconds between samples [s]."""
    ending: str = ""
    """Why the episode ended before its length (``payload dropped``, ``a robot fell``, ``unstable``), or empty."""

    def __post_init__(self) -> None:
        T = len(self.body_q)
        if T < 1:
            raise DecplmError("a recorded episode needs at least one sample")
        for name in ("time", "command", "target_pose", "pad_position", "pad_force"):
            if len(getattr(self, name)) != T:
                raise DecplmError(f"recorded episode: {name} has {len(getattr(self, name))} samples, body_q {T}")

    @property
    def step_count(self) -> int:
        """Control steps the episode ran (samples after the start)."""
        return len(self.body_q) - 1

    @property
    def duration(self) -> float:
        """The episode's length [s]: its control steps times the control step."""
        return self.step_count * self.control_dt

    @classmethod
    def from_result(cls, result) -> RecordedEpisode:
        """World 0's first episode of an :class:`decplm.sim.evaluation.EvaluationResult` run with ``record_replay``."""
        if result.replay_body_q is None or result.env is None:
            raise DecplmError("the evaluation was run without record_replay=True: nothing to animate")
        traces = result.traces
        endings = (("payload dropped", traces.payload_dropped[0]), ("a robot fell", traces.robot_fallen[0].any()), ("unstable", traces.unstable[0]))
        return cls(
            body_q=result.replay_body_q, time=result.replay_time, command=result.replay_command,
            target_pose=result.replay_target_pose, pad_position=result.replay_pad_position, pad_force=result.replay_pad_force,
            payload_body=int(result.env.scene.payload_body[0]), rest_height=float(result.traces.rest_height[0]),
            control_dt=float(result.control_dt), ending=", ".join(name for name, ended in endings if ended),
        )


@dataclass(frozen=True)
class BodyTriangles:
    """One world's collision shapes as triangles in their bodies' frames, and the payload's outline."""

    triangles: np.ndarray
    """``(F, 3, 3)`` triangle corners in the frame of the body that carries them [m]."""
    body: np.ndarray
    """``(F,)`` index of that body among the world's bodies."""
    color: np.ndarray
    """``(F, 3)`` RGB colour of each triangle."""
    payload_edges: np.ndarray
    """``(E, 2, 3)`` the payload's feature edges (its outline) in the payload's frame [m]."""


def _shape_mesh(kind: int, scale: np.ndarray, source):
    """A coarse trimesh of a Newton shape in its own frame, or None for shapes no body shows (planes, ...)."""
    import newton
    import trimesh

    geo = newton.GeoType
    if kind == geo.BOX:
        return trimesh.creation.box(extents=2.0 * scale)
    if kind == geo.SPHERE:
        return trimesh.creation.icosphere(subdivisions=0, radius=float(scale[0]))
    if kind == geo.ELLIPSOID:
        mesh = trimesh.creation.icosphere(subdivisions=0, radius=1.0)
        return mesh.apply_scale(scale)
    if kind == geo.CAPSULE:  # Newton: (radius, half height), along z
        return trimesh.creation.capsule(height=2.0 * float(scale[1]), radius=float(scale[0]), count=[8, 4])
    if kind == geo.CYLINDER:
        return trimesh.creation.cylinder(radius=float(scale[0]), height=2.0 * float(scale[1]), sections=12)
    if kind == geo.CONE:
        mesh = trimesh.creation.cone(radius=float(scale[0]), height=2.0 * float(scale[1]), sections=12)
        return mesh.apply_translation((0.0, 0.0, -float(scale[1])))
    if kind in (geo.MESH, geo.CONVEX_MESH) and source is not None:
        mesh = trimesh.Trimesh(np.asarray(source.vertices, dtype=float) * scale, np.asarray(source.indices).reshape(-1, 3))
        if len(mesh.faces) > MAX_MESH_FACES:
            hull = mesh.convex_hull
            if len(hull.faces) > MAX_MESH_FACES:  # a hull of V points has at most 2 V - 4 faces
                share = np.linspace(0, len(hull.vertices) - 1, MAX_MESH_FACES // 2).round().astype(int)
                hull = trimesh.convex.convex_hull(hull.vertices[share])
            return hull
        trimesh.repair.fix_normals(mesh)  # outward faces: the top view leaves out those facing down
        return mesh
    return None


def _rotation_matrices(quaternions: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` rotation matrices of ``(..., 4)`` unit quaternions xyzw."""
    x, y, z, w = np.moveaxis(np.asarray(quaternions, dtype=np.float64), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def body_triangles(model, world_count: int, payload_body: int, world: int = 0) -> BodyTriangles:
    """The collision shapes of world ``world``'s bodies, as :class:`BodyTriangles`.

    Args:
        model: the Newton model (``shape_body``, ``shape_type``, ``shape_scale``, ``shape_transform``, ``shape_source``).
        world_count: worlds in the model (bodies are laid out world by world).
        payload_body: index of the payload among the world's bodies.
        world: which world.
    """
    bodies_per_world = model.body_count // world_count
    first = world * bodies_per_world
    shape_body = model.shape_body.numpy()
    shape_type = model.shape_type.numpy()
    shape_scale = model.shape_scale.numpy().astype(np.float64)
    shape_transform = model.shape_transform.numpy().astype(np.float64)
    labels = list(model.shape_label)
    triangles, bodies, colors, edges = [], [], [], []
    for shape in np.flatnonzero((shape_body >= first) & (shape_body < first + bodies_per_world)):
        mesh = _shape_mesh(int(shape_type[shape]), shape_scale[shape], model.shape_source[shape])
        if mesh is None:
            continue
        local = int(shape_body[shape]) - first
        pose = shape_transform[shape]
        rotation = _rotation_matrices(pose[3:7])
        corners = mesh.vertices[mesh.faces] @ rotation.T + pose[:3]
        if local == payload_body:
            color = PAYLOAD_COLOR
            feature = mesh.face_adjacency_edges[mesh.face_adjacency_angles > math.radians(30.0)]
            edges.append(mesh.vertices[feature] @ rotation.T + pose[:3])
        else:
            color = PAD_COLOR if labels[shape].rsplit("/", 1)[-1] == "pad" else ROBOT_COLOR
        triangles.append(corners)
        bodies.append(np.full(len(corners), local))
        colors.append(np.broadcast_to(np.asarray(color, dtype=float), (len(corners), 3)))
    if not triangles:
        raise DecplmError(f"world {world} has no shapes to draw")
    return BodyTriangles(
        np.concatenate(triangles), np.concatenate(bodies), np.concatenate(colors),
        np.concatenate(edges) if edges else np.zeros((0, 2, 3)),
    )


def _posed(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """``points`` (``(..., 3)``, in a frame) placed at ``pose`` (``(7,)``, position and quaternion xyzw)."""
    return points @ _rotation_matrices(pose[3:7]).T + pose[:3]


def _normals(triangles: np.ndarray) -> np.ndarray:
    """``(F, 3)`` unit normals of ``(F, 3, 3)`` triangles (counter-clockwise corners face outward)."""
    normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)


def _shaded(triangles: np.ndarray, colors: np.ndarray) -> np.ndarray:
    return np.clip(colors * (0.5 + 0.5 * np.abs(_normals(triangles) @ LIGHT_DIRECTION))[:, None], 0.0, 1.0)


def frame_samples(episode: RecordedEpisode, fps: float) -> tuple[np.ndarray, int]:
    """The samples an animation at about ``fps`` frames a second shows, and the control steps each frame lasts.

    A frame shows the sample at its start and lasts a whole number of control steps, so the frames together last the
    episode (rounded up to a whole frame); an episode that never stepped is one frame.
    """
    if not (fps > 0 and math.isfinite(fps)):
        raise DecplmError(f"frames per second must be a positive number, got {fps}")
    stride = max(1, round(1.0 / (fps * episode.control_dt)))
    return np.arange(0, max(episode.step_count, 1), stride), stride


def write_episode_animation(
    path: str | Path,
    geometry: BodyTriangles,
    episode: RecordedEpisode,
    *,
    title: str | None = None,
    fps: float = 12.5,
    dpi: int = 80,
) -> Path:
    """Write ``episode`` as an animated GIF (or MP4) at real time: a 3/4 view following the payload and a top view.

    Args:
        path: output ``.gif`` or ``.mp4`` (:func:`check_animation_path`).
        geometry: the world's shapes (:func:`body_triangles`).
        episode: the recorded trajectory.
        title: first line of the title (e.g. policy, payload and team); the time and the command follow.
        fps: frames a second asked for; each frame lasts the whole number of control steps nearest to ``1 / fps``.
        dpi: resolution of the 9.6 x 4.4 inch figure (80: 768 x 352 pixels).

    Returns:
        ``path``.
    """
    path = check_animation_path(path)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    body_q = np.asarray(episode.body_q, dtype=np.float64)
    if geometry.body.max() >= body_q.shape[1]:
        raise DecplmError(f"the shapes belong to {geometry.body.max() + 1} bodies, the episode has {body_q.shape[1]}")
    samples, stride = frame_samples(episode, fps)
    frame_ms = int(round(1000.0 * stride * episode.control_dt))
    figure = plt.figure(figsize=(9.6, 4.4), dpi=dpi)
    try:
        draw, animated = _episode_figure(figure, geometry, episode, title)
        path.parent.mkdir(parents=True, exist_ok=True)
        sink = _GifFrames(path, frame_ms) if path.suffix.lower() == ".gif" else _Mp4Frames(path, frame_ms)
        with sink:
            for frame in _blitted_frames(figure, draw, animated, samples):
                sink.add(frame)
    finally:
        plt.close(figure)
    return path


def _episode_figure(figure, geometry: BodyTriangles, episode: RecordedEpisode, title: str | None):
    """Lay the two panels out on ``figure``; returns ``draw(sample, final)``, which sets every moving artist to that
    sample (the final frame also says why the episode ended early, if it did), and the moving artists (the 3/4 view's axes as a
    whole: its limits follow the payload)."""
    from matplotlib.collections import LineCollection, PolyCollection
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    body_q = np.asarray(episode.body_q, dtype=np.float64)
    payload_path = body_q[:, episode.payload_body, :3]
    target_path = np.asarray(episode.target_pose, dtype=np.float64)[:, :3]

    def world_triangles(k: int) -> np.ndarray:
        rotations = _rotation_matrices(body_q[k, :, 3:7])[geometry.body]
        return np.einsum("fij,fkj->fki", rotations, geometry.triangles) + body_q[k, geometry.body, None, :3]

    first = world_triangles(0)
    # The 3/4 view keeps the team's footprint at the start in view around the payload; the top view holds the episode.
    half = np.linalg.norm(first.reshape(-1, 3)[:, :2] - payload_path[0, :2], axis=1).max() + 0.1
    z_top = max(0.6, float(body_q[:, :, 2].max()) + 0.2)
    every_xy = np.concatenate([body_q[:, :, :2].reshape(-1, 2), target_path[:, :2]])
    centre_xy = (every_xy.min(axis=0) + every_xy.max(axis=0)) / 2
    span = (every_xy.max(axis=0) - every_xy.min(axis=0)).max() / 2 + 0.3

    view = figure.add_axes((0.0, 0.04, 0.58, 0.84), projection="3d")
    view.set_proj_type("persp", focal_length=0.5)
    view.view_init(elev=20, azim=-30)
    view.set_axis_off()
    view.computed_zorder = False  # ground first, then the bodies, then the target on top (a ghost one sees through)
    view.set_zlim(0.0, z_top)
    view.set_box_aspect((1.0, 1.0, z_top / (2 * half)), zoom=1.5)
    grid = Line3DCollection([], colors=[(0.78, 0.78, 0.78)], linewidths=0.6, zorder=0)
    solids = Poly3DCollection(first, edgecolors="none", antialiased=False, zorder=1)
    target_lines = Line3DCollection([], colors=[TARGET_COLOR], linewidths=1.2, zorder=2)
    for artist in (grid, solids, target_lines):
        view.add_collection3d(artist, autolim=False)

    top = figure.add_axes((0.6, 0.1, 0.38, 0.72))
    top.set_xlim(centre_xy[0] - span, centre_xy[0] + span)
    top.set_ylim(centre_xy[1] - span, centre_xy[1] + span)
    top.set_aspect("equal")
    top.grid(alpha=0.3)
    top.set_xlabel("x [m]", fontsize=8)
    top.set_ylabel("y [m]", fontsize=8)
    top.tick_params(labelsize=7)
    top_solids = PolyCollection([], edgecolors="none", antialiased=False, zorder=1)
    top_target = LineCollection([], colors=[TARGET_COLOR], linewidths=1.0, zorder=3)
    top.add_collection(top_solids, autolim=False)
    top.add_collection(top_target, autolim=False)
    (payload_trail,) = top.plot([], [], "-", color=PAYLOAD_COLOR, linewidth=1.2, zorder=2, label="payload path")
    (target_trail,) = top.plot([], [], "--", color=TARGET_COLOR, linewidth=1.0, zorder=2, label="target path")
    robot_count = episode.pad_position.shape[1]
    pads = top.scatter(np.zeros(robot_count), np.zeros(robot_count), s=16, zorder=4, edgecolors=[PAD_COLOR], linewidths=1.2,
                       label="pad (filled: pressing)")
    top.legend(loc="upper right", fontsize=6, framealpha=0.8)
    top_title = top.set_title(" ", fontsize=8)
    heading = figure.suptitle(" ", fontsize=9)

    def draw(k: int, final: bool) -> None:
        triangles = world_triangles(k)
        colors = _shaded(triangles, geometry.color)
        centre = payload_path[k]
        low, high = centre[:2] - half, centre[:2] + half
        view.set_xlim(low[0], high[0])
        view.set_ylim(low[1], high[1])
        lines = [np.arange(math.ceil(low[axis] / GROUND_GRID), math.floor(high[axis] / GROUND_GRID) + 1) * GROUND_GRID for axis in (0, 1)]
        grid.set_segments([[(x, low[1], 0.0), (x, high[1], 0.0)] for x in lines[0]] + [[(low[0], y, 0.0), (high[0], y, 0.0)] for y in lines[1]])
        solids.set_verts(triangles)
        solids.set_facecolor(colors)
        target = _posed(geometry.payload_edges, episode.target_pose[k])
        target_lines.set_segments(target)
        # From above: only faces turned up show, the low ones first so the highest cover them.
        facing_up = np.flatnonzero(_normals(triangles)[:, 2] > 1e-3)
        order = facing_up[np.argsort(triangles[facing_up, :, 2].max(axis=1))]
        top_solids.set_verts(triangles[order][:, :, :2])
        top_solids.set_facecolor(colors[order])
        top_target.set_segments(target[:, :, :2])
        payload_trail.set_data(payload_path[: k + 1, 0], payload_path[: k + 1, 1])
        target_trail.set_data(target_path[: k + 1, 0], target_path[: k + 1, 1])
        pads.set_offsets(episode.pad_position[k, :, :2])
        pads.set_facecolors([PAD_COLOR if f > CONTACT_FORCE_THRESHOLD else (1.0, 1.0, 1.0) for f in episode.pad_force[k]])
        top_title.set_text("top view; pad normal forces " + " / ".join(f"{f:.0f}" for f in episode.pad_force[k]) + " N")
        vx, vy, wz, h = (_plain(c) for c in episode.command[k])
        lift = _plain(payload_path[k, 2] - episode.rest_height)
        heading.set_text((f"{title}\n" if title else "") + f"t = {float(episode.time[k]):5.2f} s   command v_x {vx:+.2f} m/s, "
                         f"v_y {vy:+.2f} m/s, w_z {wz:+.2f} rad/s, h {h:.2f} m   (payload lift {lift:+.2f} m)"
                         + (f"   ended: {episode.ending}" if final and episode.ending else ""))

    animated = [view, top_solids, top_target, payload_trail, target_trail, pads, top_title, heading]
    return draw, animated


def _plain(value: float) -> float:
    """``value`` rounded to 2 decimals without a negative zero (so a held command does not read -0.00)."""
    return round(float(value), 2) + 0.0


def _blitted_frames(figure, draw, animated, samples: np.ndarray):
    """Yield each sample's frame as ``(height, width, 3)`` uint8 RGB: the still parts (axes, ticks, labels, legend)
    are drawn once and restored under each frame, and only the moving artists are drawn over them."""
    canvas = figure.canvas
    for artist in animated:
        artist.set_animated(True)
    canvas.draw()
    background = canvas.copy_from_bbox(figure.bbox)
    for index, k in enumerate(samples):
        draw(int(k), index == len(samples) - 1)
        canvas.restore_region(background)
        for artist in animated:
            figure.draw_artist(artist)
        yield np.asarray(canvas.buffer_rgba())[:, :, :3].copy()


GIF_COLOURS = 48
"""Colours of an animated GIF's one palette (the figures are flat shaded faces, lines and text)."""


class _GifFrames:
    """Frames into an animated GIF (pillow), each shown ``frame_ms`` milliseconds, looping.

    Every frame is mapped onto one palette of :data:`GIF_COLOURS` colours, drawn from the first, middle and last
    frames, without dithering: flat faces stay flat, and frames alike but for what moved are stored as their
    differences (a palette of each frame's own would change every pixel's index)."""

    def __init__(self, path: Path, frame_ms: int):
        self.path, self.frame_ms, self.frames = path, frame_ms, []

    def __enter__(self):
        return self

    def add(self, rgb: np.ndarray) -> None:
        self.frames.append(rgb)

    def __exit__(self, kind, error, trace):
        if kind is not None or not self.frames:
            return
        from PIL import Image

        picks = [self.frames[0], self.frames[len(self.frames) // 2], self.frames[-1]]
        palette = Image.fromarray(np.concatenate(picks, axis=0)).quantize(GIF_COLOURS, method=Image.Quantize.MEDIANCUT)
        images = [Image.fromarray(rgb).quantize(palette=palette, dither=Image.Dither.NONE) for rgb in self.frames]
        images[0].save(self.path, save_all=True, append_images=images[1:], duration=self.frame_ms, loop=0, optimize=True)


class _Mp4Frames:
    """Frames piped as raw RGB into ffmpeg (the binary matplotlib's ``FFMpegWriter`` finds), H.264 in an MP4."""

    def __init__(self, path: Path, frame_ms: int):
        self.path, self.frame_ms, self.process = path, frame_ms, None

    def __enter__(self):
        return self

    def add(self, rgb: np.ndarray) -> None:
        import subprocess

        if self.process is None:
            height, width = rgb.shape[:2]
            command = [FFMpegWriter.bin_path(), "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{width}x{height}",
                       "-framerate", f"{1000.0 / self.frame_ms:g}", "-i", "-", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2",
                       "-c:v", "libx264", "-pix_fmt", "yuv420p", str(self.path)]
            self.process = subprocess.Popen(command, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
        self.process.stdin.write(np.ascontiguousarray(rgb).tobytes())

    def __exit__(self, kind, error, trace):
        if self.process is None:
            return
        self.process.stdin.close()
        message = self.process.stderr.read().decode(errors="replace").strip()
        if self.process.wait() != 0 and kind is None:
            raise DecplmError(f"ffmpeg could not write {self.path}: {message.splitlines()[-1] if message else 'no message'}")


def write_animation_from_result(path: str | Path, result, title: str | None = None, **options) -> Path:
    """:func:`write_episode_animation` of world 0's first episode of an evaluation run with ``record_replay``."""
    check_animation_path(path)
    episode = RecordedEpisode.from_result(result)
    geometry = body_triangles(result.env.model, result.env.world_count, episode.payload_body)
    return write_episode_animation(path, geometry, episode, title=title, **options)
