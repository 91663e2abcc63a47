"""Real sensor formats in and out: Livox LVX/LVX2, PCD, PLY, LAS/LAZ, ROS bags, MCAP, NumPy, CSV.

Readers are chosen by suffix (`read_frames`), or by name (`reader_names`). Libraries for the
optional formats (laspy, rosbags, plyfile, pyarrow) load only when such a file is read or written.
"""

from __future__ import annotations

from liswarm.io.registry import read_frames, reader_for, reader_names
from liswarm.io.writers import write_frames

__all__ = [
    "read_frames",
    "reader_for",
    "reader_names",
    "write_frames",
    "write_las",
    "write_lvx2",
    "write_pcd",
    "write_ros2_bag",
    "write_table",
]


def write_pcd(path, frame, *, binary: bool = True):
    """One frame as a PCD file (x y z intensity t, float32); see `liswarm.io.pcd.write_pcd`."""
    from liswarm.io.pcd import write_pcd as _write

    return _write(path, frame, binary=binary)


def write_las(path, frames):
    """Frames as one LAS 1.4 / LAZ file with gps_time; see `liswarm.io.las.write_las`."""
    from liswarm.io.las import write_las as _write

    return _write(path, frames)


def write_lvx2(path, frames, **kwargs):
    """Frames as a Livox LVX2 file; see `liswarm.io.lvx2.write_lvx2`."""
    from liswarm.io.lvx2 import write_lvx2 as _write

    return _write(path, frames, **kwargs)


def write_ros2_bag(path, frames, **kwargs):
    """Frames as a ROS2 bag of sensor_msgs/PointCloud2; see `liswarm.io.ros.write_ros2_bag`."""
    from liswarm.io.ros import write_ros2_bag as _write

    return _write(path, frames, **kwargs)


def write_table(rows, path):
    """A dict of equal-length columns as .csv or .parquet; see `liswarm.tables.write_table`."""
    from liswarm.tables import write_table as _write

    return _write(rows, path)
