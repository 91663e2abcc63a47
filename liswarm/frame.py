"""`Frame`: one LiDAR sweep, the unit every stage consumes."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from liswarm.errors import InputError

__all__ = ["Frame"]


def _check_array(name: str, value, dtype, ndim: int, cols: int | None = None) -> np.ndarray:
    if not isinstance(value, np.ndarray):
        raise InputError(f"Frame.{name}: expected a numpy array, got {type(value).__name__}")
    if value.dtype != dtype:
        raise InputError(f"Frame.{name}: expected dtype {np.dtype(dtype).name}, got {value.dtype}")
    if value.ndim != ndim or (cols is not None and value.shape[1] != cols):
        want = "[N, 3]" if cols else "[N]"
        raise InputError(f"Frame.{name}: expected shape {want}, got {list(value.shape)}")
    return value


@dataclass
class Frame:
    """One sweep of the sensor.

    Attributes:
        points: positions [m], float32, shape [point_count, 3], sensor frame (z up).
        reflectivity: float32 [point_count], Livox scale 0-255; NaN where the format has none.
        offset_s: float32 [point_count], time of each point after ``time_s`` [s].
        time_s: frame start [s] (float64).
        index: frame number in its sequence.
        truth: optional int32 [point_count], object id per point (-1 = background), simulated data.
        dropped_invalid: rows dropped by `Frame.from_arrays` because a coordinate was NaN/inf.
        dropped_empty: (0, 0, 0) rows dropped by a reader (beams with no return).
    """

    points: np.ndarray
    reflectivity: np.ndarray
    offset_s: np.ndarray
    time_s: float = 0.0
    index: int = 0
    truth: np.ndarray | None = None
    dropped_invalid: int = 0
    dropped_empty: int = 0
    source: str = field(default="", compare=False)

    def __post_init__(self):
        self._check_layout()
        if not np.isfinite(self.points).all():
            raise InputError(
                "Frame.points: contains NaN/inf rows; build frames with Frame.from_arrays, "
                "which drops and counts them"
            )
        self._check_time()

    def _check_layout(self) -> None:
        _check_array("points", self.points, np.float32, 2, 3)
        n = self.points.shape[0]
        for name in ("reflectivity", "offset_s"):
            arr = _check_array(name, getattr(self, name), np.float32, 1)
            if arr.shape[0] != n:
                raise InputError(f"Frame.{name}: has {arr.shape[0]} rows, points has {n}")
        if self.truth is not None:
            _check_array("truth", self.truth, np.int32, 1)
            if self.truth.shape[0] != n:
                raise InputError(f"Frame.truth: has {self.truth.shape[0]} rows, points has {n}")

    def _check_time(self) -> None:
        if not np.isfinite(self.time_s):
            raise InputError(f"Frame.time_s: must be finite, got {self.time_s}")

    @classmethod
    def _of_finite_points(cls, points, reflectivity, offset_s, *, time_s: float, index: int,
                          dropped_invalid: int = 0, dropped_empty: int = 0, source: str = "") -> Frame:
        """`Frame(...)` for points the caller has just made finite (the readers of `liswarm.io`,
        which drop and count NaN/inf rows while decoding): the same frame and checks, without the
        constructor's second NaN/inf pass over every point."""
        frame = cls.__new__(cls)
        frame.points, frame.reflectivity, frame.offset_s = points, reflectivity, offset_s
        frame.time_s, frame.index, frame.truth = time_s, index, None
        frame.dropped_invalid, frame.dropped_empty, frame.source = dropped_invalid, dropped_empty, source
        frame._check_layout()
        frame._check_time()
        return frame

    @property
    def point_count(self) -> int:
        return int(self.points.shape[0])

    @classmethod
    def from_arrays(
        cls,
        points,
        *,
        reflectivity=None,
        offset_s=None,
        time_s: float = 0.0,
        index: int = 0,
        truth=None,
        drop_zero_rows: bool = False,
        source: str = "",
    ) -> Frame:
        """Builds a frame from any numeric arrays, casting to the frame's dtypes.

        Rows whose coordinates are NaN/inf are dropped and counted in ``dropped_invalid``;
        with ``drop_zero_rows`` the (0, 0, 0) padding rows of Livox dumps are dropped and
        counted in ``dropped_empty``. Missing reflectivity becomes NaN, missing offsets 0.

        Raises:
            InputError: on a wrong shape, a non-numeric dtype or mismatched lengths.
        """
        where = f"{source}: " if source else ""
        pts = np.asarray(points)
        if pts.dtype.kind not in "fiu" or pts.ndim != 2 or pts.shape[1] != 3:
            raise InputError(f"{where}points: expected numeric shape [N, 3], got {pts.dtype} {list(pts.shape)}")
        n = pts.shape[0]

        def column(name, value, fill, dtype):
            if value is None:
                return np.full(n, fill, dtype=dtype)
            arr = np.asarray(value)
            if arr.dtype.kind not in "fiu" or arr.shape != (n,):
                raise InputError(f"{where}{name}: expected numeric shape [{n}], got {arr.dtype} {list(arr.shape)}")
            return arr.astype(dtype, copy=False)

        refl = column("reflectivity", reflectivity, np.nan, np.float32)
        offs = column("offset_s", offset_s, 0.0, np.float32)
        tru = None if truth is None else column("truth", truth, -1, np.int32)
        pts = pts.astype(np.float32, copy=False)

        keep = np.isfinite(pts).all(axis=1)
        if offset_s is not None:
            # a point without a valid time cannot be placed in the sweep: drop and count it too
            keep &= np.isfinite(offs)
        dropped_invalid = int(n - keep.sum())
        dropped_empty = 0
        if drop_zero_rows:
            zero = (pts == 0).all(axis=1) & keep
            dropped_empty = int(zero.sum())
            keep &= ~zero
        if dropped_invalid or dropped_empty:
            pts, refl, offs = pts[keep], refl[keep], offs[keep]
            tru = None if tru is None else tru[keep]
        return cls(
            points=np.ascontiguousarray(pts),
            reflectivity=np.ascontiguousarray(refl),
            offset_s=np.ascontiguousarray(offs),
            time_s=float(time_s),
            index=int(index),
            truth=None if tru is None else np.ascontiguousarray(tru),
            dropped_invalid=dropped_invalid,
            dropped_empty=dropped_empty,
            source=source,
        )

    def subset(self, mask: np.ndarray) -> Frame:
        """A frame of the rows where ``mask`` is true (same time and index)."""
        return Frame(
            points=self.points[mask],
            reflectivity=self.reflectivity[mask],
            offset_s=self.offset_s[mask],
            time_s=self.time_s,
            index=self.index,
            truth=None if self.truth is None else self.truth[mask],
            dropped_invalid=self.dropped_invalid,
            dropped_empty=self.dropped_empty,
            source=self.source,
        )
