"""The space DBSCAN clusters in (`ClusterConfig.space`).

- ``"metric"``: positions as they are; eps is the same at every range (the paper's way).
- ``"angular"``: (azimuth, elevation) as arc lengths at ``reference_range_m``, plus range. A LiDAR's
  beams are a fixed angle apart, so a far drone's few returns are metres apart while a near
  drone's are centimetres apart: a fixed angle resolves two drones 30 cm apart at 50 m and still
  joins a drone's sparse returns at 200 m. Azimuth is taken about +x (the sensor's boresight by
  the conventions), so clusters straddling the -x axis (behind the sensor) would split.
"""

from __future__ import annotations

from liswarm.capacity import grown_capacity
from liswarm.config import ClusterConfig
from liswarm.device import init_warp
from liswarm.errors import InputError

__all__ = ["SPACES", "ClusterSpace"]

SPACES = ("metric", "angular")


class ClusterSpace:
    """Maps clustered points into the space DBSCAN runs in, reusing one buffer.

    Args:
        space: "metric" or "angular".
        reference_range_m: range [m] at which angular eps equals metric eps.
        capacity: points the buffer holds before it grows.
        device: Warp device.
    """

    def __init__(self, space: str, *, reference_range_m: float = 100.0, capacity: int = 1 << 16, device=None):
        if space not in SPACES:
            raise InputError(f"cluster.space: unknown space {space!r} (valid: {', '.join(SPACES)})")
        if not reference_range_m > 0:
            raise InputError(f"cluster.reference_range_m: must be > 0, got {reference_range_m}")
        self.wp = init_warp()
        self.space = space
        self.reference_range_m = float(reference_range_m)
        self.device = device
        self.coords = None
        if space == "angular":
            self.coords = self.wp.zeros(max(int(capacity), 1), dtype=self.wp.vec3, device=device)

    @classmethod
    def from_config(cls, config: ClusterConfig, *, capacity: int = 1 << 16, device=None) -> ClusterSpace:
        """The space of a `ClusterConfig` section (its space and reference_range_m)."""
        return cls(config.space, reference_range_m=config.reference_range_m, capacity=capacity, device=device)

    def bound(self, max_range_m: float) -> float:
        """An upper bound on |coordinate| of mapped points whose range is at most ``max_range_m``."""
        if self.space == "metric":
            return float(max_range_m)
        return max(float(max_range_m), 3.1416 * self.reference_range_m)

    def reserve(self, count: int) -> bool:
        """Grows the buffer to ``count`` rows (`grown_capacity`); True if it was reallocated.

        Call it outside CUDA graph capture: `run` then allocates nothing.
        """
        if self.space == "metric" or count <= self.coords.shape[0]:
            return False
        rows = grown_capacity(count, self.coords.shape[0])
        self.coords = self.wp.zeros(rows, dtype=self.wp.vec3, device=self.device)
        return True

    def run(self, points, count: int):
        """The first ``count`` points mapped into the clustering space (``points`` itself if metric)."""
        if self.space == "metric" or count == 0:
            return points
        wp = self.wp
        self.reserve(count)
        from liswarm.kernels import cluster_space as k

        wp.launch(k.compute_angular_coordinates, dim=count, inputs=[points, self.reference_range_m],
                  outputs=[self.coords], device=self.device)
        return self.coords
