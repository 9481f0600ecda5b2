"""Rigid bodies and placements: the square substrate, the pyramidal AFM tip, rotations (model.md §8)."""

from __future__ import annotations

import numpy as np

from sootdem_cli.pairs import pairs_within


def substrate_triangles(size: float) -> np.ndarray:
    """The reference's square of side ``size`` in the plane z = 0, centred at the origin, as two triangles."""
    h = 0.5 * size
    v = np.array([[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]])
    return np.array([[v[0], v[1], v[2]], [v[2], v[3], v[0]]])


def tip_triangles(apex, r_part: float) -> np.ndarray:
    """Three-facet open pyramid with its apex at ``apex`` (model.md §8.3): base 5 r above the apex."""
    apex = np.asarray(apex, np.float64)
    b0 = apex + r_part * np.array([-6.0, -3.0, 5.0])
    b1 = apex + r_part * np.array([6.0, -3.0, 5.0])
    b2 = apex + r_part * np.array([0.0, 6.0, 5.0])
    return np.array([[b0, b1, apex], [b1, b2, apex], [b2, b0, apex]])


def rotation_xyz(rot_x: float, rot_y: float, rot_z: float) -> np.ndarray:
    """R = Rx(rot_x) Ry(rot_y) Rz(rot_z), angles in degrees: z is applied first (the reference's order)."""
    ax, ay, az = np.radians([rot_x, rot_y, rot_z])
    cx, sx, cy, sy, cz, sz = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), np.cos(az), np.sin(az)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rx @ ry @ rz


def stable_rotation(x: np.ndarray) -> np.ndarray:
    """Rotation that turns the outward normal of the convex-hull face nearest the centroid of ``x`` to -z.

    A rigid body pulled onto a plane rests on a hull face whose foot of the centroid lies inside it; the face
    whose plane is nearest the centroid always qualifies (its foot cannot lie outside it, or a nearer face
    would exist), and it is the orientation with the centroid lowest. Fewer than four points, or points in
    one plane, have no such face: the identity is returned.
    """
    from scipy.spatial import ConvexHull, QhullError

    x = np.asarray(x, np.float64)
    if len(x) < 4:
        return np.eye(3)
    try:
        hull = ConvexHull(x)
    except QhullError:
        return np.eye(3)
    centre = x.mean(axis=0)
    # hull.equations rows are (n, c) with n . p + c <= 0 inside: the distance of the centre is -(n . centre + c).
    dist = -(hull.equations[:, :3] @ centre + hull.equations[:, 3])
    n = hull.equations[int(np.argmin(dist)), :3]
    target = np.array([0.0, 0.0, -1.0])
    axis = np.cross(n, target)
    s, c = np.linalg.norm(axis), float(n @ target)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / s
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + s * kx + (1.0 - c) * (kx @ kx)


def unhindered(x: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Primaries with no other primary above them within a horizontal distance of r_i + r_j (§8.3)."""
    free = np.ones(len(x), bool)
    pairs = pairs_within(x[:, :2], 2.0 * float(radius.max()))
    if len(pairs) == 0:
        return free
    a, b = pairs[:, 0], pairs[:, 1]
    over = np.hypot(x[b, 0] - x[a, 0], x[b, 1] - x[a, 1]) < radius[a] + radius[b]
    free[a[over & (x[b, 2] > x[a, 2])]] = False
    free[b[over & (x[a, 2] > x[b, 2])]] = False
    return free


def mesh_of(triangles: np.ndarray, offset=(0.0, 0.0, 0.0)):
    """(points, triangle indices) of a body for the VTU writer."""
    pts = triangles.reshape(-1, 3) + np.asarray(offset)
    return pts, np.arange(len(pts)).reshape(-1, 3)
