"""liswarm: find, recognise and track every drone of a swarm in LiDAR point clouds.

`import liswarm` stays light: Warp, torch and readers' libraries load when first used.
"""

from __future__ import annotations

__version__ = "0.1.0"

from liswarm.errors import InputError
from liswarm.frame import Frame

__all__ = ["Frame", "InputError", "__version__", "dbscan", "io"]


def __getattr__(name: str):
    """``liswarm.io`` loads on first use (readers and writers; `import liswarm` stays light)."""
    if name == "io":
        import importlib

        return importlib.import_module("liswarm.io")
    raise AttributeError(f"module 'liswarm' has no attribute {name!r}")


def dbscan(points, eps: float, min_points: int, *, device=None):
    """Exact DBSCAN on a hash grid; labels equal scikit-learn's (see liswarm.stages.cluster)."""
    from liswarm.stages.cluster import dbscan as _dbscan

    return _dbscan(points, eps, min_points, device=device)
