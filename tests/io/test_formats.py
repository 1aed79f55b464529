"""Scan files by format: the same points come back from every format, and damaged files say what is wrong."""

from __future__ import annotations

import io

import numpy as np
import pytest

from poleimage.errors import ScanFormatError
from poleimage.io.formats import read_scan_bytes, sniff_format
from poleimage.io.writers import write_las, write_npy, write_ply

PTS = np.array([[1.5, -2.25, 0.5, 0.25], [10.0, 3.0, -1.75, 1.0], [-4.5, 0.125, 2.0, 0.5]], np.float32)


def _pcd(data: str) -> bytes:
    """A PCD of PTS with any DATA kind, even ones the reader refuses (the fuzzer's writer makes the two it
    reads)."""
    head = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\n"
        f"TYPE F F F F\nCOUNT 1 1 1 1\nWIDTH {len(PTS)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\n"
        f"POINTS {len(PTS)}\nDATA {data}\n"
    ).encode()
    if data == "binary":
        return head + PTS.astype("<f4").tobytes()
    return head + "".join(" ".join(f"{v:g}" for v in row) + "\n" for row in PTS).encode()


def _ply() -> bytes:
    return write_ply(PTS)


def _npy() -> bytes:
    return write_npy(PTS)


def _las(compressed: bool) -> bytes:
    return write_las(PTS, compressed)


@pytest.mark.parametrize(
    ("name", "make", "fmt"),
    [
        ("s.bin", lambda: PTS.astype("<f4").tobytes(), "kitti"),
        ("s.pcd", lambda: _pcd("ascii"), "pcd"),
        ("s.pcd", lambda: _pcd("binary"), "pcd"),
        ("s.ply", _ply, "ply"),
        ("s.npy", _npy, "npy"),
        ("s.las", lambda: _las(False), "las"),
        ("s.laz", lambda: _las(True), "las"),
    ],
    ids=["kitti", "pcd-ascii", "pcd-binary", "ply", "npy", "las", "laz"],
)
def test_every_format_reads_the_same_points(name: str, make: object, fmt: str) -> None:
    raw = make()  # type: ignore[operator]
    assert sniff_format(raw, name) == fmt
    got = read_scan_bytes(raw, name)
    assert got.dtype == np.float32 and got.shape == (3, 4)
    np.testing.assert_allclose(got, PTS, atol=1e-3)


def test_sniffing_goes_by_content_not_by_name() -> None:
    assert sniff_format(_ply(), "scan.bin") == "ply"
    assert sniff_format(_npy(), None) == "npy"


@pytest.mark.parametrize(
    ("raw", "name", "says"),
    [
        (_pcd("binary")[:-5], "s.pcd", "truncated"),
        (_pcd("binary_compressed"), "s.pcd", "binary_compressed"),
        (_pcd("ascii").replace(b"FIELDS x y z intensity", b"FIELDS a b c intensity"), "s.pcd", "no x, y, z"),
        (_ply()[:-7], "s.ply", "PLY"),
        (_las(False)[:200], "s.las", "LAS"),
        (b"PK\x03\x04 zip", "s.zip", "unknown scan format"),
        (b"", "s.bin", "empty"),
        (_pcd("ascii").replace(b"COUNT 1 1 1 1", b"COUNT 0 1 1 1"), "s.pcd", "pcd"),
        (_pcd("binary").replace(b"POINTS 3", b"POINTS -1"), "s.pcd", "pcd"),
        (_las(False)[:100] + (4_000_000_000).to_bytes(4, "little") + _las(False)[104:], "s.las", "claims"),
    ],
    ids=[
        "pcd-truncated",
        "pcd-compressed",
        "pcd-no-xyz",
        "ply-truncated",
        "las-truncated",
        "zip",
        "empty",
        "pcd-count-0",
        "pcd-negative-points",
        "las-huge-vlr-count",
    ],
)
def test_damaged_files_raise_a_clear_error(raw: bytes, name: str, says: str) -> None:
    with pytest.raises(ScanFormatError, match=says):
        read_scan_bytes(raw, name)


def test_an_npz_archive_is_not_a_scan() -> None:
    buf = io.BytesIO()
    np.savez(buf, points=PTS)
    with pytest.raises(ScanFormatError, match="npz"):
        read_scan_bytes(buf.getvalue(), "s.npy", fmt="npy")
