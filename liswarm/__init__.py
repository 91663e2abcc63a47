"""liswarm: find, recognise and track every drone of a swarm in LiDAR point clouds.

`import liswarm` stays light: Warp, torch and readers' libraries load when first used.
"""

from __future__ import annotations

__version__ = "0.1.0"

from liswarm.errors import InputError
from liswarm.frame import Frame

__all__ = ["Frame", "InputError", "__version__", "dbscan"]


def dbscan(points, eps: float, min_points: int, *, device=None):
    """Exact DBSCAN on a hash grid; labels equal scikit-learn's (see liswarm.stages.cluster)."""
    from liswarm.stages.cluster import dbscan as _dbscan

    return _dbscan(points, eps, min_points, device=device)
