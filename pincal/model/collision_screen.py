"""Collision checks of many configurations at once, with the answers of one check at a time.

:meth:`pincal.model.configurations.CollisionChecker.collision` asks coal about every collision
pair of one configuration (Pinocchio's ``computeCollisions``): 0.4-1.7 ms for the UR5, two thirds
of it in the mesh-against-floor pairs (coal tests every triangle against the half-space). Drawing
100,000 valid configurations took most of ``pincal simulate --poses 100000``'s 431 s.

:class:`CollisionScreen` decides the same question for a batch of configurations, in three steps:

1. *Floor, exactly.* A mesh touches the floor half-space ``z <= floor`` when its lowest triangle
   vertex does: the heights of its triangles' vertices for every configuration, one matrix
   product per geometry, for the configurations that the box of those vertices (its lowest
   corner above the floor) and a few extreme vertices (one below it) do not settle. Boxes and
   spheres have closed forms. A lowest point within :data:`AMBIGUOUS` of the floor is left to coal.
2. *Pairs far apart.* Two geometries whose bounding spheres (coal's local AABB: centre and
   radius, placed by Pinocchio) are more than :data:`AMBIGUOUS` apart cannot collide.
3. *Coal for the rest*: ``computeCollision`` on the pairs left, configuration by configuration,
   stopping at the first collision, exactly as ``computeCollisions`` does.

Steps 1 and 2 only skip work whose answer is certain, so every configuration gets the answer
``collision(q) is None`` gives (``tests/test_configurations.py`` checks it on thousands).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pinocchio as pin

#: Margin [m] within which the closed-form tests leave a pair to coal (rounding of two computations).
AMBIGUOUS = 1e-9

#: Configurations per chunk (their placements stay small in memory).
CHUNK = 4096


def _support_points(geometry: object) -> np.ndarray | None:
    """Points whose lowest one is the geometry's lowest point (its frame), or None for an unsupported shape."""
    import coal

    if isinstance(geometry, coal.BVHModelBase):
        vertices = np.asarray(geometry.vertices(), dtype=float)
        used = np.unique(np.array([[t[0], t[1], t[2]] for t in map(geometry.tri_indices, range(geometry.num_tris))]))
        return vertices[used] if used.size else None
    if isinstance(geometry, coal.Box):
        h = np.asarray(geometry.halfSide, dtype=float)
        return np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float) * h
    return None


def _height_bounds(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The box of ``points`` (centre, half extents, in their frame) and their extreme points along 26 directions."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    grid = np.array([[a, b, c] for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1) if (a, b, c) != (0, 0, 0)])
    extreme = np.unique(np.argmin(points @ grid.T, axis=0))
    return 0.5 * (lo + hi), 0.5 * (hi - lo), points[extreme]


class CollisionScreen:
    """The batch form of a :class:`pincal.model.configurations.CollisionChecker` (see the module docstring).

    Args:
        model: The twin model the checker uses.
        geometry: Its geometry model, collision pairs included.
        floor: Index of the floor geometry (a half-space ``z <= d``), or -1 for none.
        expand_many: Independent configurations ``(n, nq)`` -> the twin's ``(n, twin nq)``.
    """

    def __init__(
        self,
        model: pin.Model,
        geometry: pin.GeometryModel,
        floor: int,
        expand_many: Callable[[np.ndarray], np.ndarray],
    ):
        self.model, self.geometry, self.floor, self.expand_many = model, geometry, floor, expand_many
        self._data = model.createData()
        self._geom_data = pin.GeometryData(geometry)
        objects = list(geometry.geometryObjects)
        self.pairs = np.array([(p.first, p.second) for p in geometry.collisionPairs], dtype=int).reshape(-1, 2)
        active = np.array(self._geom_data.activeCollisionPairs, dtype=bool)
        disabled = np.array([o.disableCollision for o in objects], dtype=bool)
        margins = np.array([r.security_margin for r in self._geom_data.collisionRequests], dtype=float)
        self.usable = bool(active.all() and not disabled.any() and not margins.any())
        self.centres, self.radii = np.zeros((len(objects), 3)), np.full(len(objects), np.inf)
        self.support: dict[int, np.ndarray] = {}
        self.bounds: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.floor_height = 0.0
        for k, o in enumerate(objects):
            if k == floor:
                self.floor_height = float(o.geometry.d)
                # the checker's floor: normal +z, at the root (anything else goes to coal)
                self.usable &= bool(np.array_equal(np.asarray(o.geometry.n), [0.0, 0.0, 1.0]) and o.parentJoint == 0)
                self.usable &= bool(np.array_equal(o.placement.homogeneous, np.eye(4)))
                continue
            o.geometry.computeLocalAABB()
            self.centres[k], self.radii[k] = np.asarray(o.geometry.aabb_center), float(o.geometry.aabb_radius)
            points = _support_points(o.geometry)
            if points is not None:
                self.support[k] = points
                self.bounds[k] = _height_bounds(points)
        parents = [o.parentJoint for o in objects]
        self._joints = sorted(set(parents))
        self._parent_slot = np.array([self._joints.index(j) for j in parents], dtype=int)
        self._local = np.array([o.placement.homogeneous for o in objects])  # oMg = oMi[parent] placement

    def _poses(self, q: np.ndarray) -> np.ndarray:
        """Each geometry's placement ``oMg`` at each twin configuration: shape ``(n, ngeoms, 4, 4)``.

        One forward pass per configuration; the placements of the geometries' parent joints
        read once each, the geometries' own placements applied to the whole batch.
        """
        model, data = self.model, self._data
        joints = self._joints
        H = np.empty((len(q), len(joints), 4, 4))
        forward, oMi = pin.forwardKinematics, data.oMi
        for i, x in enumerate(q):
            forward(model, data, x)
            for k, j in enumerate(joints):
                H[i, k] = oMi[j].homogeneous
        return H[:, self._parent_slot] @ self._local

    def _floor_verdict(self, body: int, down: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Step 1 for one geometry: 1 below the floor, -1 above it, 0 within :data:`AMBIGUOUS` (coal decides).

        ``down`` (rows: the world z axis in the geometry's frame) and ``z`` (its origin's height)
        give each support point's height ``P @ down + z``. Two cheap bounds settle most
        configurations first: the lowest corner of the points' box is no higher than the lowest
        point (above the floor: -1), and a few extreme points are no lower (one below it: 1);
        the lowest point of every support point decides the rest, as before.
        """
        centre, half, extreme = self.bounds[body]
        floor = self.floor_height
        verdict = np.zeros(len(z), dtype=np.int8)
        lower = down @ centre - np.abs(down) @ half + z - floor  # the box's lowest corner
        upper = (extreme @ down.T).min(axis=0) + z - floor  # the lowest of a few support points
        verdict[lower > 2 * AMBIGUOUS] = -1
        verdict[upper < -2 * AMBIGUOUS] = 1
        rest = np.flatnonzero((lower <= 2 * AMBIGUOUS) & (upper >= -2 * AMBIGUOUS))
        if rest.size:
            gap = (self.support[body] @ down[rest].T).min(axis=0) + z[rest] - floor
            verdict[rest] = np.where(gap > AMBIGUOUS, -1, np.where(gap < -AMBIGUOUS, 1, 0))
        return verdict

    def valid(self, q: np.ndarray) -> np.ndarray:
        """Which configurations of ``q`` (shape ``(n, nq)``) collide with nothing."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        return np.concatenate([self._valid(q[s : s + CHUNK]) for s in range(0, len(q), CHUNK)] or [np.ones(0, bool)])

    def _valid(self, q: np.ndarray) -> np.ndarray:
        q = self.expand_many(q)
        H = self._poses(q)
        n, m = len(q), len(self.pairs)
        verdict = np.zeros((n, m), dtype=np.int8)  # 0 ask coal, 1 collides, -1 cannot collide
        for j, (a, b) in enumerate(self.pairs.tolist()):
            if self.floor in (a, b):
                body = b if a == self.floor else a
                if body in self.support:
                    verdict[:, j] = self._floor_verdict(body, H[:, body, 2, :3], H[:, body, 2, 3])
                continue
            ca = np.einsum("nij,j->ni", H[:, a, :3, :3], self.centres[a]) + H[:, a, :3, 3]
            cb = np.einsum("nij,j->ni", H[:, b, :3, :3], self.centres[b]) + H[:, b, :3, 3]
            apart = np.sqrt(np.einsum("ij,ij->i", ca - cb, ca - cb)) > self.radii[a] + self.radii[b] + AMBIGUOUS
            verdict[apart, j] = -1
        collides = (verdict == 1).any(axis=1)
        out = ~collides
        model, data, geometry, gdata = self.model, self._data, self.geometry, self._geom_data
        for i in np.flatnonzero(~collides & (verdict == 0).any(axis=1)):
            pin.updateGeometryPlacements(model, data, geometry, gdata, q[i])
            for j in np.flatnonzero(verdict[i] == 0).tolist():
                if pin.computeCollision(geometry, gdata, j):
                    out[i] = False
                    break
        return out
