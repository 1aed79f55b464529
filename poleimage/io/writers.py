"""Scan files written in every format the readers of ``poleimage.io.formats`` read: what a test, the fuzzer or
a robot's own tooling makes from an (N, 4) float32 array of x, y, z (metres) and intensity."""

from __future__ import annotations

import io
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

F32 = npt.NDArray[np.float32]


def write_pcd(points: F32, binary: bool = True, points_claimed: int | None = None) -> bytes:
    """A PCD v0.7 file, binary or ASCII; ``points_claimed`` makes its header lie about the count."""
    n = len(points)
    head = (
        "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
        f"WIDTH {points_claimed or n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {points_claimed or n}\n"
        f"DATA {'binary' if binary else 'ascii'}\n"
    ).encode()
    if binary:
        return head + np.ascontiguousarray(points, "<f4").tobytes()
    return head + "\n".join(" ".join(f"{v:.4f}" for v in row) for row in points).encode() + b"\n"


def write_ply(points: F32) -> bytes:
    """A binary PLY file of one ``vertex`` element with x, y, z and intensity (plyfile)."""
    from plyfile import PlyData, PlyElement

    dtype = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4")]
    v = np.empty(len(points), dtype=dtype)
    for k, name in enumerate(("x", "y", "z", "intensity")):
        v[name] = points[:, k]
    buf = io.BytesIO()
    PlyData([PlyElement.describe(v, "vertex")]).write(buf)
    return buf.getvalue()


def write_npy(array: npt.NDArray[np.generic]) -> bytes:
    """A ``.npy`` file of any array, without pickles."""
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getvalue()


def write_las(points: F32, compressed: bool = False) -> bytes:
    """A LAS 1.2 file (LAZ when ``compressed``) at millimetre scale, intensity 0..1 as 16 bits (laspy)."""
    import laspy

    header = laspy.LasHeader(point_format=0, version="1.2")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.zeros(3)
    las = laspy.LasData(header)
    las.x, las.y, las.z = points[:, 0], points[:, 1], points[:, 2]
    las.intensity = np.round(np.clip(points[:, 3], 0, 1) * 65535).astype(np.uint16)
    buf = io.BytesIO()
    las.write(buf, do_compress=compressed)
    return buf.getvalue()


# every format by name: the file name that tells it and its writer
WRITERS: dict[str, tuple[str, Callable[[F32], bytes]]] = {
    "kitti": ("scan.bin", lambda p: np.ascontiguousarray(p, "<f4").tobytes()),
    "pcd-binary": ("scan.pcd", lambda p: write_pcd(p, True)),
    "pcd-ascii": ("scan.pcd", lambda p: write_pcd(p, False)),
    "ply": ("scan.ply", write_ply),
    "npy": ("scan.npy", lambda p: write_npy(p.astype(np.float32))),
    "las": ("scan.las", lambda p: write_las(p, False)),
    "laz": ("scan.laz", lambda p: write_las(p, True)),
}
