"""Round bounds as inscribed polytopes: linear constraints the QP enforces exactly.

The OCP's round bounds (the torque ball and horizontal-force disc of U, the speed
ball) are replaced by polytopes inscribed in them. A Gauss-Newton SQP-RTI step sees
no curvature of a nonlinear bound, so with ||.|| <= r as a nonlinear constraint its
iterates slide along the tangent plane and leave the ball; a linear constraint is
exact in every QP. Inscribed means conservative: the polytope's facets are pulled in
until its farthest vertex lies on the sphere, and the polytope is turned so that a
vertex (where it reaches the full radius) points along a chosen direction, e.g.
the direction of travel, where the full bound matters most.
"""

from __future__ import annotations

import functools

import numpy as np
import numpy.typing as npt
from scipy.spatial import HalfspaceIntersection

from iap.model.producible_set import fibonacci_sphere
from iap.model.types import FloatArray


@functools.cache
def _ball_facets(n: int) -> tuple[FloatArray, float, FloatArray]:
    """Normals, the inscribed bound for radius 1, and the unit direction of a vertex."""
    normals = fibonacci_sphere(n)
    hs = HalfspaceIntersection(np.hstack([normals, -np.ones((n, 1))]), np.zeros(3))
    radii = np.linalg.norm(hs.intersections, axis=1)
    k = int(np.argmax(radii))
    return normals, 1.0 / radii[k], hs.intersections[k] / radii[k]


def _rotation_taking(a: FloatArray, b: FloatArray) -> FloatArray:
    """The least rotation taking unit vector a to unit vector b."""
    v = np.cross(a, b)
    c = float(a @ b)
    if c < -1 + 1e-12:  # opposite: half turn about any axis normal to a
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        out: FloatArray = 2 * np.outer(axis, axis) - np.eye(3)
        return out
    V = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    rot: FloatArray = np.eye(3) + V + V @ V / (1 + c)
    return rot


def ball_polytope(
    n: int, radius: float, vertex_along: npt.ArrayLike | None = None
) -> tuple[FloatArray, FloatArray]:
    """(normals (n, 3), bounds (n,)): {x : normals x <= bounds} lies inside the ball.

    ``vertex_along``: a direction where the polytope reaches the full radius.
    """
    normals, scale, vertex = _ball_facets(n)
    if vertex_along is not None and np.linalg.norm(vertex_along) > 1e-9:
        d = np.asarray(vertex_along, dtype=float) / np.linalg.norm(vertex_along)
        normals = normals @ _rotation_taking(vertex, d).T
    return normals, np.full(n, radius * scale)


def disc_polygon(
    n: int, radius: float, vertex_angle_rad: float = 0.0
) -> tuple[FloatArray, FloatArray]:
    """(normals (n, 2), bounds (n,)): the regular n-gon inscribed in the disc, with a
    vertex at ``vertex_angle_rad``."""
    angles = vertex_angle_rad + np.pi / n + 2 * np.pi * np.arange(n) / n
    normals = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    return normals, np.full(n, radius * np.cos(np.pi / n))
