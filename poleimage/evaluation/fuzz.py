"""A fuzzer of scan files: from one good scan, files in every format the service reads, then broken in the
ways files break (cut short, random bytes, flipped header bytes, NaN and huge coordinates, wrong dtypes and
shapes, no points, too few points, headers that lie about their size). The service must answer each with a
4xx and store nothing, or accept it as a scan; never a 5xx."""

from __future__ import annotations

import io
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

F32 = npt.NDArray[np.float32]


@dataclass(frozen=True)
class FuzzCase:
    kind: str  # what was done to the file
    filename: str
    content: bytes


def write_pcd(points: F32, binary: bool = True, points_claimed: int | None = None) -> bytes:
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
    from plyfile import PlyData, PlyElement

    dtype = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4")]
    v = np.empty(len(points), dtype=dtype)
    for k, name in enumerate(("x", "y", "z", "intensity")):
        v[name] = points[:, k]
    buf = io.BytesIO()
    PlyData([PlyElement.describe(v, "vertex")]).write(buf)
    return buf.getvalue()


def write_npy(array: npt.NDArray[np.generic]) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getvalue()


def write_las(points: F32, compressed: bool = False) -> bytes:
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


WRITERS: dict[str, tuple[str, Callable[[F32], bytes]]] = {
    "kitti": ("scan.bin", lambda p: np.ascontiguousarray(p, "<f4").tobytes()),
    "pcd-binary": ("scan.pcd", lambda p: write_pcd(p, True)),
    "pcd-ascii": ("scan.pcd", lambda p: write_pcd(p, False)),
    "ply": ("scan.ply", write_ply),
    "npy": ("scan.npy", lambda p: write_npy(p.astype(np.float32))),
    "las": ("scan.las", lambda p: write_las(p, False)),
    "laz": ("scan.laz", lambda p: write_las(p, True)),
}


def fuzz_cases(points: F32, n: int, seed: int = 0) -> Iterator[FuzzCase]:
    """``n`` broken (or borderline) files made from ``points`` (N, 4) float32, a good scan."""
    rng = np.random.default_rng(seed)
    fmts = list(WRITERS)
    small = points[rng.choice(len(points), min(len(points), 20_000), replace=False)]
    good = {f: WRITERS[f][1](small) for f in fmts}
    kinds = ["truncated", "random", "flipped", "nan", "huge", "dtype", "shape", "empty", "few", "lies"]
    for k in range(n):
        kind = kinds[k % len(kinds)]
        fmt = fmts[int(rng.integers(len(fmts)))]
        name, write = WRITERS[fmt]
        raw = good[fmt]
        if kind == "truncated":
            cut = int(rng.integers(0, len(raw)))
            yield FuzzCase(f"{fmt} cut at {cut} of {len(raw)} bytes", name, raw[:cut])
        elif kind == "random":
            size = int(rng.choice([1, 15, 16, 17, 128, 4096, 65536]))
            blob = rng.integers(0, 256, size, dtype=np.uint8).tobytes()
            yield FuzzCase(f"{size} random bytes named {name}", name, blob)
        elif kind == "flipped":
            body = bytearray(raw)
            span = min(len(body), 512)
            for pos in rng.integers(0, span, int(rng.integers(1, 9))):
                body[pos] = int(rng.integers(0, 256))
            yield FuzzCase(f"{fmt} with header bytes changed", name, bytes(body))
        elif kind == "nan":
            bad = small.copy()
            rows = rng.integers(0, len(bad), int(rng.integers(1, 50)))
            bad[rows, int(rng.integers(0, 3))] = rng.choice([np.nan, np.inf, -np.inf])
            if fmt in ("las", "laz"):  # LAS stores integers: no NaN can be written
                fmt, (name, write) = "npy", WRITERS["npy"]
            yield FuzzCase(f"{fmt} with NaN or infinite coordinates", name, write(bad))
        elif kind == "huge":
            bad = small.copy()
            scale = float(10.0 ** rng.uniform(6.5, 38))
            bad[:, :3] *= np.float32(min(scale, 3e38 / max(float(np.abs(bad[:, :3]).max()), 1.0)))
            if fmt in ("las", "laz"):
                fmt, (name, write) = "kitti", WRITERS["kitti"]
            yield FuzzCase(f"{fmt} with coordinates x{scale:.1e}", name, write(bad))
        elif kind == "dtype":
            dt = rng.choice(["<i8", "<f2", "<f8", "<c8", "|b1", "|u1", ">f4"])
            arr = small.astype(dt) if dt != "<c8" else small.astype(np.complex64)
            yield FuzzCase(f"npy of dtype {dt}", "scan.npy", write_npy(arr))
        elif kind == "shape":
            shapes: list[tuple[int, ...]] = [
                (len(small),),
                (len(small), 2),
                (len(small), 5),
                (len(small), 4, 1),
            ]
            shape = shapes[int(rng.integers(len(shapes)))]
            arr = np.resize(small, shape).astype(np.float32)
            yield FuzzCase(f"npy of shape {shape}", "scan.npy", write_npy(arr))
        elif kind == "empty":
            yield FuzzCase(f"{fmt} with no points", name, write(small[:0]))
        elif kind == "few":
            m = int(rng.integers(1, 1000))
            yield FuzzCase(f"{fmt} with {m} points", name, write(small[:m]))
        else:  # a header claiming more (or fewer) points than the file holds
            claim = int(rng.choice([len(small) + 1, len(small) * 1000, 10**12, max(len(small) // 2, 1)]))
            if fmt.startswith("pcd"):
                yield FuzzCase(f"pcd claiming {claim} points", "scan.pcd", write_pcd(small, True, claim))
            elif fmt == "ply":
                head = raw.replace(
                    f"element vertex {len(small)}".encode(), f"element vertex {claim}".encode()
                )
                yield FuzzCase(f"ply claiming {claim} vertices", "scan.ply", head)
            elif fmt.startswith("la"):
                body = bytearray(raw)
                body[107:111] = (claim % 2**32).to_bytes(4, "little")  # legacy point count of LAS 1.2
                yield FuzzCase(f"{fmt} claiming {claim % 2**32} points", name, bytes(body))
            else:
                yield FuzzCase(f"{fmt} of {len(raw) - 3} bytes", name, raw[:-3])
