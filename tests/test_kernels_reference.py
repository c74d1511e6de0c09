"""NumPy references shared by the kernel tests (no tests here): quaternion maths in (x, y, z, w) order,
transforms as 7 floats (position, quaternion), Warp's PCG random stream, and seeded random inputs."""

from __future__ import annotations

import numpy as np
import warp as wp

SIZES = [(1, 1), (1, 3), (4096, 10)]
"""(world_count, robot_count) every kernel test runs at: one world, a small team, and the large case."""


# ----------------------------------------------------------------------------------------------------
# quaternions and transforms, float64
# ----------------------------------------------------------------------------------------------------


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (..., 4) xyzw quaternions."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotates (..., 3) vectors by (..., 4) unit quaternions."""
    xyz = q[..., :3]
    w = q[..., 3:4]
    t = 2.0 * np.cross(xyz, v)
    return v + w * t + np.cross(xyz, t)


def quat_rotate_inv(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    return quat_rotate(quat_conjugate(q), v)


def quat_from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64)
    angle = np.asarray(angle, dtype=np.float64)
    half = 0.5 * angle[..., None]
    return np.concatenate([axis * np.sin(half), np.cos(half)], axis=-1)


def transform_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Composition a ∘ b of (..., 7) transforms."""
    position = a[..., :3] + quat_rotate(a[..., 3:], b[..., :3])
    return np.concatenate([position, quat_multiply(a[..., 3:], b[..., 3:])], axis=-1)


def transform_inverse(a: np.ndarray) -> np.ndarray:
    q_inv = quat_conjugate(a[..., 3:])
    return np.concatenate([-quat_rotate(q_inv, a[..., :3]), q_inv], axis=-1)


def transform_point(a: np.ndarray, p: np.ndarray) -> np.ndarray:
    return a[..., :3] + quat_rotate(a[..., 3:], p)


def yaw_of_quat(q: np.ndarray) -> np.ndarray:
    """Heading of a rotation, as the kernels define it (its +x, or ∓z when +x is vertical)."""
    x_axis = quat_rotate(q, np.broadcast_to([1.0, 0.0, 0.0], q[..., :3].shape))
    z_axis = quat_rotate(q, np.broadcast_to([0.0, 0.0, 1.0], q[..., :3].shape))
    fallback = -z_axis * np.sign(x_axis[..., 2:3])
    horizontal = np.hypot(x_axis[..., 0], x_axis[..., 1])
    return np.where(
        horizontal < 1e-6, np.arctan2(fallback[..., 1], fallback[..., 0]), np.arctan2(x_axis[..., 1], x_axis[..., 0])
    )


def rotate_planar(yaw: np.ndarray, v: np.ndarray) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1], v[..., 2]], axis=-1)


# ----------------------------------------------------------------------------------------------------
# random inputs
# ----------------------------------------------------------------------------------------------------


def random_quats(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    q = rng.normal(size=(*shape, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def random_transforms(rng: np.random.Generator, shape: tuple[int, ...], scale: float = 1.0) -> np.ndarray:
    return np.concatenate([rng.uniform(-scale, scale, size=(*shape, 3)), random_quats(rng, shape)], axis=-1)


def to_warp(array: np.ndarray, dtype, device: str) -> wp.array:
    """float64 NumPy → float32 Warp array of ``dtype``; vector dtypes take the trailing axis."""
    return wp.array(np.ascontiguousarray(array, dtype=np.float32), dtype=dtype, device=device)


def from_warp(array: wp.array) -> np.ndarray:
    return array.numpy().astype(np.float64)


# ----------------------------------------------------------------------------------------------------
# Warp's PCG random stream (warp/native/rand.h), for exact references of the random kernels
# ----------------------------------------------------------------------------------------------------

_MASK = np.uint64(0xFFFFFFFF)


def pcg(state: np.ndarray) -> np.ndarray:
    s = np.asarray(state, dtype=np.uint64) & _MASK
    b = (s * np.uint64(747796405) + np.uint64(2891336453)) & _MASK
    c = (((b >> ((b >> np.uint64(28)) + np.uint64(4))) ^ b) * np.uint64(277803737)) & _MASK
    return ((c >> np.uint64(22)) ^ c) & _MASK


def rand_init(seed, offset) -> np.ndarray:
    seed = np.asarray(seed, dtype=np.int64).astype(np.uint64) & _MASK
    offset = np.asarray(offset, dtype=np.int64).astype(np.uint64) & _MASK
    return pcg((seed + pcg(offset)) & _MASK)


def stream_for(seed: int, step: int, item: np.ndarray) -> np.ndarray:
    """decplm.kernels.rng.stream_for for an array of items."""
    step_state = pcg(rand_init(seed, step))  # randi advances, then returns the state as int32
    step_seed = step_state.astype(np.uint32).view(np.int32).astype(np.int64)
    return rand_init(step_seed, item)


class PcgStream:
    """Vectorized stand-in for a per-item Warp random state: randf/randn advance every item at once."""

    def __init__(self, state: np.ndarray):
        self.state = np.asarray(state, dtype=np.uint64)

    def randf(self, low: float = 0.0, high: float = 1.0) -> np.ndarray:
        self.state = pcg(self.state)
        unit = (self.state >> np.uint64(8)).astype(np.float32) * np.float32(1.0 / 16777216.0)
        return (np.float32(high - low) * unit + np.float32(low)).astype(np.float64)

    def randn(self) -> np.ndarray:
        u1 = self.randf().astype(np.float32)
        u2 = self.randf().astype(np.float32)
        radius = np.sqrt(np.float32(-2.0) * np.log(u1 + np.float32(5.96e-8)))
        return (radius * np.cos(np.float32(2.0 * np.pi) * u2)).astype(np.float64)
