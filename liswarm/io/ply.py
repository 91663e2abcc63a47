"""PLY point clouds (ascii or binary) via plyfile: the ``vertex`` element's x y z, intensity, time."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from liswarm.io._common import Cloud, bad, optional_import, split_time_field

__all__ = ["load_ply"]

_INTENSITY = ("intensity", "reflectivity", "scalar_intensity", "i")
_TIME = ("t", "time", "timestamp", "offset_time", "time_offset", "scalar_time")


def load_ply(path) -> Cloud:
    """Reads one PLY file as one frame.

    Raises:
        InputError: not a PLY file, no vertex element, no x/y/z property, or truncated data.
    """
    path = Path(path)
    plyfile = optional_import("plyfile", "PLY")
    try:
        data = plyfile.PlyData.read(str(path))
    except Exception as err:  # plyfile raises PlyParseError, PlyHeaderParseError, ValueError, EOFError
        raise bad(path, getattr(err, "line", None) and f"line {err.line}" or "", f"not a readable PLY file: "
                  f"{type(err).__name__}: {err}") from None
    if "vertex" not in data:
        raise bad(path, "header", "no 'vertex' element")
    vert = data["vertex"].data
    lower = {n.lower(): n for n in vert.dtype.names}
    missing = [a for a in "xyz" if a not in lower]
    if missing:
        raise bad(path, "header",
                  f"vertex has no {'/'.join(missing)} property (properties: {' '.join(vert.dtype.names)})")
    xyz = np.stack([np.asarray(vert[lower[a]], np.float64) for a in "xyz"], axis=1)
    refl = next((np.asarray(vert[lower[k]], np.float32) for k in _INTENSITY if k in lower), None)
    t = next((np.asarray(vert[lower[k]]) for k in _TIME if k in lower), None)
    if t is None:
        return Cloud(points=xyz, reflectivity=refl)
    offs, start = split_time_field(t)
    return Cloud(points=xyz, reflectivity=refl, offset_s=offs, time_s=start)
