"""Task-space reference trajectories: square, hexagon, circle.

A trajectory maps time to a tool0 position and orientation through the task-progress
variable phi = clip(t / duration, 0, 1): position and orientation are interpolated
linearly in phi between vertices (slerp for the orientation), as in the paper. After the
duration the reference holds the last point, so an MPC horizon reaching past the end sees
a resting target.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twin_cosim.twin.outcome import InputError

# tool0 z axis pointing down, x along base y: the UR10e's usual "tool down" pose.
TOOL_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])

# A centre in front of the base, 0.69 m out and 0.45 m up, where the UR10e holds the tool
# down with its elbow well away from the limits.
DEFAULT_CENTER = (-0.69, -0.17, 0.45)

PLANES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}

# Neighbouring vertices differ by 2 * tilt; the slerp between them (log_so3) is defined
# for angles below 180 degrees, so |tilt| must stay below 90.
MAX_TILT_DEG = 90.0

# np.clip's ufunc: np.clip itself goes through two Python wrappers to reach it.
_clip = np._core.umath.clip


def _skew(w: np.ndarray) -> np.ndarray:
    """Batch of skew matrices, w: (n, 3)."""
    z = np.zeros(len(w))
    return np.stack(
        [
            np.stack([z, -w[:, 2], w[:, 1]], -1),
            np.stack([w[:, 2], z, -w[:, 0]], -1),
            np.stack([-w[:, 1], w[:, 0], z], -1),
        ],
        -2,
    )


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula for a batch of rotation vectors (n, 3) -> (n, 3, 3)."""
    theta = np.linalg.norm(w, axis=1)
    small = theta < 1e-12
    th = np.where(small, 1.0, theta)
    a = np.where(small, 1.0, np.sin(th) / th)
    b = np.where(small, 0.5, (1.0 - np.cos(th)) / th**2)
    k = _skew(w)
    return np.eye(3) + a[:, None, None] * k + b[:, None, None] * (k @ k)


def log_so3(r: np.ndarray) -> np.ndarray:
    """Rotation vector of one rotation matrix (angles below pi)."""
    c = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    theta = math.acos(c)
    v = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if theta < 1e-12:
        return 0.5 * v
    return theta / (2.0 * math.sin(theta)) * v


@dataclass(frozen=True)
class Trajectory:
    """A closed piecewise path through ``vertices`` (k+1 rows, last = first), with one
    orientation per vertex, or a circle when ``circle_radius`` is set."""

    name: str
    center: np.ndarray
    duration: float
    vertices: np.ndarray  # (k+1, 3)
    rotations: np.ndarray  # (k+1, 3, 3)
    circle_radius: float = 0.0
    plane: str = "xy"

    @property
    def closed_length(self) -> float:
        if self.circle_radius > 0.0:
            return 2.0 * math.pi * self.circle_radius
        return float(np.linalg.norm(np.diff(self.vertices, axis=0), axis=1).sum())

    def phi(self, t: np.ndarray | float) -> np.ndarray:
        return np.clip(np.asarray(t, dtype=float) / self.duration, 0.0, 1.0)

    def _segments(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(phi, segment index, fraction within the segment) at times t."""
        t = np.asarray(t, dtype=float)
        # ``phi`` without np.clip's Python wrapper (its ufunc, the same values): the MPC
        # samples 21 node times at every call.
        phi = _clip((t.reshape(1) if t.ndim == 0 else t) / self.duration, 0.0, 1.0)
        k = len(self.vertices) - 1
        s = phi * k
        seg = np.minimum(s.astype(int), k - 1)
        return phi, seg, s - seg

    def positions(self, t: np.ndarray) -> np.ndarray:
        """Positions (n, 3) at times t (n,): what ``sample`` returns first, without the
        orientations (the MPC sets position references at every call)."""
        phi, seg, frac = self._segments(t)
        if self.circle_radius > 0.0:
            ang = 2.0 * math.pi * phi
            i, j = PLANES[self.plane]
            p = np.repeat(self.center[None, :], len(phi), axis=0)
            p[:, i] += self.circle_radius * np.cos(ang)
            p[:, j] += self.circle_radius * np.sin(ang)
            return p
        # sides[seg] is vertices[seg + 1] - vertices[seg], the same differences computed
        # once.
        return self.vertices[seg] + frac[:, None] * self._sides()[seg]

    @property
    def constant_orientation(self) -> bool:
        """True when every vertex has the same orientation (no tilt)."""
        return not self._segment_logs().any()

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (n, 3) and rotations (n, 3, 3) at times t (n,)."""
        p = self.positions(t)
        if self.constant_orientation:  # no slerp needed
            return p, np.broadcast_to(self.rotations[0], (len(p), 3, 3))
        _, seg, frac = self._segments(t)
        logs = self._segment_logs()
        r = self.rotations[seg] @ exp_so3(frac[:, None] * logs[seg])
        return p, r

    def _sides(self) -> np.ndarray:
        # Cached on the frozen instance, like the logs below.
        cached = self.__dict__.get("_side_vectors")
        if cached is None:
            cached = self.vertices[1:] - self.vertices[:-1]
            object.__setattr__(self, "_side_vectors", cached)
        return cached

    def _segment_logs(self) -> np.ndarray:
        # Cached on the frozen instance: rotation vector of R_i^T R_{i+1} per segment.
        cached = self.__dict__.get("_logs")
        if cached is None:
            r = self.rotations
            cached = np.array([log_so3(r[i].T @ r[i + 1]) for i in range(len(r) - 1)])
            object.__setattr__(self, "_logs", cached)
        return cached


TRAJECTORY_KINDS = ("square", "hexagon", "circle")


def check_trajectory_arguments(
    kind: str, size: float, duration: float, plane: str, tilt_deg: float
) -> None:
    """Raise InputError (one line) for arguments no trajectory can be made of."""
    if kind not in TRAJECTORY_KINDS:
        raise InputError(
            f"unknown trajectory {kind!r}; choose one of {', '.join(TRAJECTORY_KINDS)}"
        )
    if not (math.isfinite(size) and size > 0.0):
        raise InputError(f"trajectory size must be > 0 m, got {size}")
    if not (math.isfinite(duration) and duration > 0.0):
        raise InputError(f"duration must be > 0 s, got {duration}")
    if plane not in PLANES:
        raise InputError(f"unknown plane {plane!r}; choose one of {', '.join(PLANES)}")
    if not (math.isfinite(tilt_deg) and abs(tilt_deg) < MAX_TILT_DEG):
        raise InputError(
            f"tilt must be a finite angle between -{MAX_TILT_DEG:g} and {MAX_TILT_DEG:g} "
            f"degrees (neighbouring vertices differ by twice it), got {tilt_deg}"
        )
    if kind == "circle" and tilt_deg != 0.0:
        # A circle has no vertices to alternate the orientation at: the tilt would be
        # accepted and do nothing.
        raise InputError("tilt applies to the vertices of a square or hexagon; a circle has none")


def make_trajectory(
    kind: str = "hexagon",
    size: float = 0.10,
    center: tuple[float, float, float] | np.ndarray = DEFAULT_CENTER,
    duration: float = 30.0,
    plane: str = "xy",
    tilt_deg: float = 0.0,
    orientation: np.ndarray = TOOL_DOWN,
) -> Trajectory:
    """A trajectory by name. ``size``: side length [m] of a square or hexagon, radius of a
    circle. ``tilt_deg``: vertex orientations alternate by +-tilt about the plane's first
    axis (0: constant orientation). The path starts at the first vertex (angle 0 from the
    centre along the plane's first axis), so the reference is continuous at t = 0."""
    check_trajectory_arguments(kind, size, duration, plane, tilt_deg)
    c = np.asarray(center, dtype=float)
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise InputError(f"centre must be 3 finite numbers in metres, got {center}")
    i, j = PLANES[plane]
    n = {"square": 4, "hexagon": 6, "circle": 1}[kind]
    if kind == "circle":
        radius = size
        verts = np.repeat(c[None, :], 2, axis=0)
        verts[:, i] += radius
    else:
        radius = size / (2.0 * math.sin(math.pi / n))
        ang = 2.0 * math.pi * np.arange(n + 1) / n
        verts = np.repeat(c[None, :], n + 1, axis=0)
        verts[:, i] += radius * np.cos(ang)
        verts[:, j] += radius * np.sin(ang)
        verts[-1] = verts[0]
    axis = np.zeros(3)
    axis[i] = 1.0
    rots = []
    for v in range(len(verts)):
        sign = 0.0 if v in (0, len(verts) - 1) else (1.0 if v % 2 else -1.0)
        tilt = exp_so3((math.radians(tilt_deg) * sign * axis)[None, :])[0]
        rots.append(tilt @ orientation)
    return Trajectory(
        name=kind,
        center=c,
        duration=float(duration),
        vertices=verts,
        rotations=np.array(rots),
        circle_radius=radius if kind == "circle" else 0.0,
        plane=plane,
    )
