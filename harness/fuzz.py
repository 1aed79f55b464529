"""A fuzzer of scan files: from one good scan, files in every format the service reads, then broken in the
ways files break (cut short, random bytes, flipped header bytes, NaN and huge coordinates, wrong dtypes and
shapes, no points, too few points, headers that lie about their size). The service must answer each with a
4xx and store nothing, or accept it as a scan; never a 5xx."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from poleimage.io.writers import WRITERS, write_npy, write_pcd

F32 = npt.NDArray[np.float32]


@dataclass(frozen=True)
class FuzzCase:
    kind: str  # what was done to the file
    filename: str
    content: bytes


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
