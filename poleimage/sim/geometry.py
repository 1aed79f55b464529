"""Triangle meshes of the simulated world, as plain numpy arrays.

Unit primitives come from Open3D once and are cached; every object is a transformed copy, so building a city
of tens of thousands of objects costs numpy work only. Every primitive is closed and outward-oriented, so the
signed-volume formula gives its volume.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]
I32 = npt.NDArray[np.int32]


@dataclass
class Mesh:
    """A triangle mesh with one semantic label per triangle.

    vertices: (V, 3) float64 world coordinates, metres.
    triangles: (T, 3) int32 vertex indices, counter-clockwise seen from outside.
    labels: (T,) uint16 SemanticKITTI class of each triangle.
    """

    vertices: F64
    triangles: I32
    labels: npt.NDArray[np.uint16]

    @staticmethod
    def empty() -> Mesh:
        return Mesh(np.zeros((0, 3)), np.zeros((0, 3), np.int32), np.zeros(0, np.uint16))

    @property
    def n_triangles(self) -> int:
        return int(self.triangles.shape[0])

    def volume(self) -> float:
        """Enclosed volume in m^3 (sum over closed parts; overlapping parts count twice)."""
        v = self.vertices[self.triangles]  # (T, 3, 3)
        return float(abs(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum()) / 6.0)

    def translated(self, offset: npt.ArrayLike) -> Mesh:
        return Mesh(self.vertices + np.asarray(offset, dtype=np.float64), self.triangles, self.labels)


def concat(meshes: list[Mesh]) -> Mesh:
    """Concatenate meshes into one (vertex indices re-based)."""
    meshes = [m for m in meshes if m.n_triangles]
    if not meshes:
        return Mesh.empty()
    offsets = np.cumsum([0] + [m.vertices.shape[0] for m in meshes[:-1]])
    return Mesh(
        np.concatenate([m.vertices for m in meshes]),
        np.concatenate([m.triangles + o for m, o in zip(meshes, offsets, strict=True)]).astype(np.int32),
        np.concatenate([m.labels for m in meshes]),
    )


@cache
def _unit(shape: str, resolution: int) -> tuple[F64, I32]:
    import open3d as o3d  # heavy: imported only where meshes are built

    if shape == "box":  # [-0.5, 0.5]^2 x [0, 1]
        m = o3d.geometry.TriangleMesh.create_box(1.0, 1.0, 1.0)
        m.translate((-0.5, -0.5, 0.0))
    elif shape == "cylinder":  # radius 1, z in [0, 1]
        m = o3d.geometry.TriangleMesh.create_cylinder(radius=1.0, height=1.0, resolution=resolution, split=1)
        m.translate((0.0, 0.0, 0.5))
    elif shape == "sphere":  # radius 1, centred
        m = o3d.geometry.TriangleMesh.create_icosahedron(radius=1.0)
        if resolution > 0:
            m = m.subdivide_loop(number_of_iterations=resolution)
    else:
        raise ValueError(f"unknown primitive {shape!r}")
    verts = np.asarray(m.vertices, dtype=np.float64).copy()
    tris = np.asarray(m.triangles, dtype=np.int32).copy()
    verts.setflags(write=False)
    tris.setflags(write=False)
    return verts, tris


def _rot_z(yaw: float) -> F64:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _place(verts: F64, tris: I32, label: int, scale: npt.ArrayLike, yaw: float, at: npt.ArrayLike) -> Mesh:
    v = (verts * np.asarray(scale, dtype=np.float64)) @ _rot_z(yaw).T + np.asarray(at, dtype=np.float64)
    return Mesh(v, tris.copy(), np.full(tris.shape[0], label, np.uint16))


def box(size: tuple[float, float, float], at: npt.ArrayLike, label: int, yaw: float = 0.0) -> Mesh:
    """A box of (length along yaw, width, height), its base centre at ``at``."""
    verts, tris = _unit("box", 0)
    return _place(verts, tris, label, size, yaw, at)


def cylinder(
    radius: float,
    height: float,
    at: npt.ArrayLike,
    label: int,
    top_radius: float | None = None,
    resolution: int = 12,
) -> Mesh:
    """A vertical (optionally tapered) cylinder standing on ``at``."""
    verts, tris = _unit("cylinder", resolution)
    v = verts.copy()
    if top_radius is not None:
        top = v[:, 2] > 0.5
        v[top, :2] *= top_radius / radius
    return _place(v, tris, label, (radius, radius, height), 0.0, at)


def beam(p0: npt.ArrayLike, p1: npt.ArrayLike, thickness: float, label: int) -> Mesh:
    """A square beam of the given thickness from point p0 to point p1 (any direction)."""
    a = np.asarray(p0, dtype=np.float64)
    b = np.asarray(p1, dtype=np.float64)
    axis = b - a
    length = float(np.linalg.norm(axis))
    verts, tris = _unit("box", 0)
    v = verts * np.array([thickness, thickness, length])
    z = axis / length
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(ref, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    rot = np.stack([x, y, z], axis=1)
    return Mesh(v @ rot.T + a, tris.copy(), np.full(tris.shape[0], label, np.uint16))


def ellipsoid(radii: tuple[float, float, float], at: npt.ArrayLike, label: int, resolution: int = 0) -> Mesh:
    """An icosphere scaled to the given radii, centred at ``at`` (a 20-face icosahedron at resolution 0)."""
    verts, tris = _unit("sphere", resolution)
    return _place(verts, tris, label, radii, 0.0, at)
