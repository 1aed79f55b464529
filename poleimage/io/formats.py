"""Scan files by format: KITTI ``.bin``, ``.pcd``, ``.ply``, ``.npy``, ``.las``/``.laz``, told apart by their
first bytes (the file name only decides for headerless KITTI ``.bin``).

Every reader returns (N, 4) float32 x, y, z (metres, sensor frame) and intensity in [0, 1] (0 where the file
has none), and raises ScanFormatError with a message that says what is wrong.
"""

from __future__ import annotations

import io
import re
from collections.abc import Callable
from typing import Literal

import numpy as np
import numpy.typing as npt

from poleimage.errors import ScanFormatError
from poleimage.io.kitti import parse_kitti_bin
from poleimage.scan import validate_points

Points = npt.NDArray[np.float32]
ScanFormat = Literal["kitti", "pcd", "ply", "npy", "las"]
FORMATS: tuple[ScanFormat, ...] = ("kitti", "pcd", "ply", "npy", "las")
MAX_SENSOR_RANGE_M = 1e6
_SUFFIX: dict[str, ScanFormat] = {
    "bin": "kitti",
    "pcd": "pcd",
    "ply": "ply",
    "npy": "npy",
    "las": "las",
    "laz": "las",
}
SUFFIXES = tuple(f".{s}" for s in _SUFFIX)  # the file name endings read here


def sniff_format(raw: bytes, filename: str | None = None) -> ScanFormat:
    """The format of a scan file from its first bytes; headerless data is KITTI ``.bin`` only when the name
    says so (or no name is given)."""
    head = raw[:64]
    if head.startswith(b"\x93NUMPY"):
        return "npy"
    if head.startswith(b"LASF"):
        return "las"
    if head.startswith(b"ply"):
        return "ply"
    if re.match(rb"\s*(#[^\n]*\n\s*)*(VERSION|FIELDS)\b", head):
        return "pcd"
    suffix = filename.rsplit(".", 1)[-1].lower() if filename and "." in filename else None
    if suffix is None or _SUFFIX.get(suffix) == "kitti":
        return "kitti"
    if suffix in _SUFFIX:
        raise ScanFormatError(f"{filename}: not a valid .{suffix} file (its header is missing or damaged)")
    raise ScanFormatError(f"{filename}: unknown scan format; send KITTI .bin, .pcd, .ply, .npy, .las or .laz")


def read_scan_bytes(raw: bytes, filename: str | None = None, fmt: ScanFormat | None = None) -> Points:
    """Parse the bytes of a scan file: (N, 4) float32 x, y, z, intensity. ``fmt`` overrides the sniffing."""
    if not raw:
        raise ScanFormatError(f"{filename or 'scan'}: the file is empty")
    kind = fmt or sniff_format(raw, filename)
    name = filename or "scan"
    readers: dict[ScanFormat, Callable[[bytes, str], Points]] = {
        "kitti": parse_kitti_bin,
        "pcd": _read_pcd,
        "ply": _read_ply,
        "npy": _read_npy,
        "las": _read_las,
    }
    if kind == "las":
        _check_las_header(raw, name)
    try:
        points = readers[kind](raw, name)
    except ScanFormatError:
        raise
    except (Exception, MemoryError) as e:  # a damaged file can trip any reader in its own way
        raise ScanFormatError(f"{name}: not a readable {kind} file ({type(e).__name__}: {e})") from e
    validate_points(points)
    if len(points) and float(np.abs(points[:, :3]).max()) > MAX_SENSOR_RANGE_M:
        raise ScanFormatError(
            f"{name}: coordinates beyond {MAX_SENSOR_RANGE_M:.0e} m: not a sensor-frame scan in metres"
        )
    return points


def _assemble(xyz: npt.NDArray[np.generic], intensity: npt.NDArray[np.generic] | None, name: str) -> Points:
    """Stack coordinates and intensity into (N, 4) float32; intensity scaled into [0, 1] when it is not."""
    try:
        pts = np.asarray(xyz, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ScanFormatError(f"{name}: coordinates are not numbers ({e})") from e
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ScanFormatError(f"{name}: coordinates must be (N, 3), got {pts.shape}")
    if intensity is not None and np.shape(intensity) != (len(pts),):
        raise ScanFormatError(f"{name}: intensity must be one number per point, got {np.shape(intensity)}")
    if not np.isfinite(pts).all():
        bad = int((~np.isfinite(pts)).any(axis=1).sum())
        raise ScanFormatError(f"{name}: {bad} points have NaN or infinite coordinates")
    out = np.zeros((len(pts), 4), np.float32)
    out[:, :3] = pts
    if intensity is not None and len(pts):
        inten = np.asarray(intensity, dtype=np.float64)
        if not np.isfinite(inten).all():
            raise ScanFormatError(f"{name}: intensity holds NaN or infinite values")
        top = float(inten.max())
        out[:, 3] = inten / top if top > 1.0 else np.clip(inten, 0.0, None)
    return out


# ---------------------------------------------------------------------------------------------------------
# PCD (the Point Cloud Library's format): a text header, then ascii or binary rows. Parsed here because no
# well-kept reader keeps the intensity field; binary_compressed (LZF) is refused with a clear message.

_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4"}
_PCD_TYPES |= {("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("U", 8): "u8", ("I", 8): "i8"}


def _read_pcd(raw: bytes, name: str) -> Points:
    header: dict[str, list[str]] = {}
    pos = 0
    while True:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise ScanFormatError(f"{name}: PCD header ends before its DATA line")
        line = raw[pos:end].decode("ascii", errors="replace").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        header[key.upper()] = vals
        if key.upper() == "DATA":
            break
    try:
        fields = header["FIELDS"]
        sizes = [int(v) for v in header["SIZE"]]
        types = header["TYPE"]
        counts = [int(v) for v in header.get("COUNT", ["1"] * len(fields))]
        n = int(header["POINTS"][0]) if "POINTS" in header else int(header["WIDTH"][0])
        data = header["DATA"][0].lower()
    except (KeyError, IndexError, ValueError) as e:
        raise ScanFormatError(f"{name}: PCD header is incomplete or malformed ({e})") from e
    if n < 0 or any(c < 1 for c in counts) or len(set(fields)) != len(fields):
        raise ScanFormatError(f"{name}: PCD header: negative POINTS, a COUNT under 1 or a repeated field")
    if not (len(fields) == len(sizes) == len(types) == len(counts)):
        raise ScanFormatError(f"{name}: PCD header's FIELDS, SIZE, TYPE and COUNT differ in length")
    missing = {"x", "y", "z"} - set(fields)
    if missing:
        raise ScanFormatError(f"{name}: PCD has no {', '.join(sorted(missing))} field")
    try:
        dtype = np.dtype(
            [
                (f, "<" + _PCD_TYPES[(t.upper(), s)], (c,))
                for f, s, t, c in zip(fields, sizes, types, counts, strict=True)
            ]
        )
    except KeyError as e:
        raise ScanFormatError(f"{name}: PCD field type {e} is not a PCD type") from e
    body = raw[pos:]
    if data == "binary":
        if len(body) < n * dtype.itemsize:
            raise ScanFormatError(
                f"{name}: PCD is truncated: {n} points need {n * dtype.itemsize} bytes, found {len(body)}"
            )
        rows = np.frombuffer(body, dtype=dtype, count=n)
    elif data == "ascii":
        try:
            table = (
                np.loadtxt(io.BytesIO(body), dtype=np.float64, ndmin=2)
                if body.strip()
                else np.zeros((0, sum(counts)))
            )
        except ValueError as e:
            raise ScanFormatError(f"{name}: PCD ascii rows are malformed ({e})") from e
        if table.shape[0] != n or (n and table.shape[1] != sum(counts)):
            raise ScanFormatError(f"{name}: PCD says {n} points of {sum(counts)} values, found {table.shape}")
        offsets = np.cumsum([0, *counts])
        return _assemble(
            table[:, [offsets[fields.index(a)] for a in "xyz"]],
            table[:, offsets[fields.index("intensity")]] if "intensity" in fields else None,
            name,
        )
    else:
        raise ScanFormatError(f"{name}: PCD DATA {data!r} is not supported; save it as binary or ascii")
    xyz = np.stack([rows[a][:, 0] for a in "xyz"], axis=1)
    return _assemble(xyz, rows["intensity"][:, 0] if "intensity" in fields else None, name)


def _read_ply(raw: bytes, name: str) -> Points:
    from plyfile import PlyData, PlyElementParseError, PlyHeaderParseError

    try:
        ply = PlyData.read(io.BytesIO(raw))
        vertex = ply["vertex"]
        xyz = np.stack([np.asarray(vertex[a]) for a in "xyz"], axis=1)
    except (PlyHeaderParseError, PlyElementParseError, KeyError, ValueError, IndexError, EOFError) as e:
        raise ScanFormatError(f"{name}: not a readable PLY point cloud ({e})") from e
    names = vertex.data.dtype.names or ()
    inten = next(
        (np.asarray(vertex[k]) for k in ("intensity", "scalar_intensity", "reflectance") if k in names), None
    )
    return _assemble(xyz, inten, name)


def _read_npy(raw: bytes, name: str) -> Points:
    try:
        arr = np.load(io.BytesIO(raw), allow_pickle=False)
    except (ValueError, EOFError, OSError) as e:
        raise ScanFormatError(f"{name}: not a readable .npy array ({e})") from e
    if not isinstance(arr, np.ndarray):
        raise ScanFormatError(f"{name}: an .npz archive, not one .npy array")
    if arr.dtype.names:
        if not {"x", "y", "z"} <= set(arr.dtype.names):
            raise ScanFormatError(f"{name}: structured .npy needs fields x, y, z, has {arr.dtype.names}")
        inten = arr["intensity"] if "intensity" in arr.dtype.names else None
        return _assemble(np.stack([arr[a] for a in "xyz"], axis=1), inten, name)
    if arr.ndim != 2 or arr.shape[1] not in (3, 4) or arr.dtype.kind not in "fiu":
        raise ScanFormatError(
            f"{name}: .npy must be a numeric (N, 3) or (N, 4) array, got {arr.dtype} {arr.shape}"
        )
    return _assemble(arr[:, :3], arr[:, 3] if arr.shape[1] == 4 else None, name)


def _check_las_header(raw: bytes, name: str) -> None:
    """Refuse LAS headers that claim more records than the file can hold, before a reader believes them
    (a 2 KB file claiming 4e9 variable-length records would keep a reader busy for hours)."""
    if len(raw) < 227:
        raise ScanFormatError(f"{name}: LAS header is truncated ({len(raw)} bytes)")
    n_vlr = int.from_bytes(raw[100:104], "little")
    fmt, rec_len = raw[104], int.from_bytes(raw[105:107], "little")
    n_points = int.from_bytes(raw[107:111], "little")
    if n_vlr * 54 > len(raw):
        raise ScanFormatError(
            f"{name}: LAS header claims {n_vlr} records, more than its {len(raw)} bytes hold"
        )
    compressed = bool(fmt & 0x80)
    if not compressed and n_points * rec_len > len(raw):
        raise ScanFormatError(
            f"{name}: LAS header claims {n_points} points, more than its {len(raw)} bytes hold"
        )


def _read_las(raw: bytes, name: str) -> Points:
    import laspy
    from laspy.errors import LaspyException

    try:
        las = laspy.read(io.BytesIO(raw))
        xyz = np.stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)], axis=1)
        inten = np.asarray(las.intensity, dtype=np.float64) / 65535.0
    except (LaspyException, ValueError, EOFError, OSError) as e:
        raise ScanFormatError(f"{name}: not a readable LAS/LAZ file ({e})") from e
    return _assemble(xyz, inten, name)
