"""Detections: the per-frame table the tracker consumes (one row per cluster)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from liswarm.errors import InputError

__all__ = ["LABELS", "Detections"]

LABELS = ("drone", "bird", "unknown")  # class names, in the order of the tracker's vote columns


@dataclass
class Detections:
    """One frame's detections, one row per detection.

    Attributes:
        position: centroids [m], shape [D, 3] float64.
        time_s: measurement time of each row [s], shape [D] float64 (frame start + mean point offset).
        size: bounding-box extent [m], shape [D, 3] float64.
        points: point count per detection, shape [D] int64.
        label: class name per row ("drone" | "bird" | "unknown"), shape [D] str.
        score: classifier confidence of ``label`` in [0, 1], shape [D] float64.
        cluster: cluster index in the frame, shape [D] int64.
        background_gap_m: gap from the detection's box to the nearest return of no detection [m],
            shape [D] (`liswarm.tracking.clutter.background_gap`; inf: none near or not measured).
    """

    position: np.ndarray
    time_s: np.ndarray
    size: np.ndarray
    points: np.ndarray
    label: np.ndarray
    score: np.ndarray
    cluster: np.ndarray
    background_gap_m: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.position = np.asarray(self.position, dtype=np.float64).reshape(-1, 3)
        count = len(self.position)
        self.time_s = _column("time_s", self.time_s, count, np.float64)
        self.size = np.asarray(self.size, dtype=np.float64).reshape(-1, 3)
        if len(self.size) != count:
            raise InputError(f"detections.size: {len(self.size)} rows, expected {count}")
        self.points = _column("points", self.points, count, np.int64)
        self.label = _column("label", self.label, count, np.dtype("<U7"))
        bad = ~np.isin(self.label, LABELS)
        if bad.any():
            raise InputError(f"detections.label: unknown class {self.label[bad][0]!r} (valid: {', '.join(LABELS)})")
        self.score = _column("score", self.score, count, np.float64)
        self.cluster = _column("cluster", self.cluster, count, np.int64)
        gap = np.full(count, np.inf) if self.background_gap_m is None else self.background_gap_m
        self.background_gap_m = _column("background_gap_m", gap, count, np.float64)
        if not np.isfinite(self.position).all():
            raise InputError("detections.position: non-finite coordinate")
        if not np.isfinite(self.time_s).all():
            raise InputError("detections.time_s: non-finite time")

    def __len__(self) -> int:
        return len(self.position)

    @classmethod
    def empty(cls) -> Detections:
        """A frame without detections."""
        return cls.from_arrays(np.zeros((0, 3)))

    @classmethod
    def from_arrays(
        cls,
        position,
        *,
        time_s=0.0,
        size=None,
        points=None,
        label="drone",
        score=1.0,
        cluster=None,
    ) -> Detections:
        """Detections from a position array; scalars broadcast to every row.

        Args:
            position: centroids [m], shape [D, 3].
            time_s: measurement time(s) [s], scalar or shape [D].
            size: extents [m], shape [D, 3]; zeros when None.
            points: point counts, shape [D]; ones when None.
            label: class name(s), scalar or shape [D].
            score: confidence(s), scalar or shape [D].
            cluster: cluster indices, shape [D]; 0..D-1 when None.
        """
        position = np.asarray(position, dtype=np.float64).reshape(-1, 3)
        count = len(position)

        def full(value, dtype):
            value = np.asarray(value, dtype=dtype)
            return np.full(count, value, dtype=dtype) if value.ndim == 0 else value

        return cls(
            position=position,
            time_s=full(time_s, np.float64),
            size=np.zeros((count, 3)) if size is None else size,
            points=np.ones(count, np.int64) if points is None else points,
            label=full(label, np.dtype("<U7")),
            score=full(score, np.float64),
            cluster=np.arange(count) if cluster is None else cluster,
        )

    @classmethod
    def from_rows(cls, rows: Iterable[Mapping], *, time_s: float = 0.0) -> Detections:
        """Detections from mappings with the columns of detections.csv.

        Each row needs ``x, y, z``; ``time_s, size_x, size_y, size_z, points, label, score,
        cluster`` are optional (defaults: ``time_s`` argument, 0, 1, "drone", 1, row index).
        """
        rows = list(rows)
        for index, row in enumerate(rows):
            missing = [key for key in ("x", "y", "z") if key not in row]
            if missing:
                raise InputError(f"detections row {index}: missing column {missing[0]!r}")
        get = lambda key, default: [row.get(key, default) for row in rows]  # noqa: E731
        return cls.from_arrays(
            np.array([get("x", 0.0), get("y", 0.0), get("z", 0.0)], dtype=np.float64).T.reshape(-1, 3),
            time_s=np.array(get("time_s", time_s), dtype=np.float64),
            size=np.array([get("size_x", 0.0), get("size_y", 0.0), get("size_z", 0.0)],
                          dtype=np.float64).T.reshape(-1, 3),
            points=np.array(get("points", 1), dtype=np.int64),
            label=np.array(get("label", "drone"), dtype=np.dtype("<U7")),
            score=np.array(get("score", 1.0), dtype=np.float64),
            cluster=np.array([row.get("cluster", i) for i, row in enumerate(rows)], dtype=np.int64),
        )


def _column(name: str, value, count: int, dtype) -> np.ndarray:
    array = np.asarray(value, dtype=dtype).reshape(-1)
    if len(array) != count:
        raise InputError(f"detections.{name}: {len(array)} rows, expected {count}")
    return array
