"""Readers and writers of scan files and data-set folders, one module per format."""

from poleimage.io.kitti import (
    read_kitti_bin,
    read_labels,
    read_poses,
    write_kitti_bin,
    write_labels,
    write_poses,
)

__all__ = ["read_kitti_bin", "read_labels", "read_poses", "write_kitti_bin", "write_labels", "write_poses"]
