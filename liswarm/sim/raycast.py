"""Host side of the ray caster: meshes on the device, per-frame item buffers, the launches.

`RayCaster` holds one `wp.Mesh` per object type (local units) and the static clutter mesh
(world units). Each frame the caller hands in the moving items (pose at the frame start and
end, scale, mesh, reflectivity); the caster rebuilds a `wp.Bvh` over their swept boxes and
casts every ray with kernels/raycast.py. Buffers are allocated once and grow geometrically.
"""

from __future__ import annotations

import numpy as np

from liswarm.capacity import grown_capacity
from liswarm.device import init_warp, resolve_device

__all__ = ["RayCaster"]

_ITEM_FIELDS = {  # name: (warp dtype name, numpy dtype, columns)
    "object": ("int32", np.int32, 0),
    "pos0": ("vec3", np.float32, 3),
    "pos1": ("vec3", np.float32, 3),
    "rot0": ("quat", np.float32, 4),
    "rot1": ("quat", np.float32, 4),
    "scale": ("float32", np.float32, 0),
    "mesh": ("int32", np.int32, 0),
    "mesh_phases": ("int32", np.int32, 0),
    "flap_phase0": ("float32", np.float32, 0),
    "flap_hz": ("float32", np.float32, 0),
    "reflectivity": ("float32", np.float32, 0),
    "lower": ("vec3", np.float32, 3),
    "upper": ("vec3", np.float32, 3),
}
_RAY_FIELDS = {
    "origins": "vec3", "directions": "vec3", "times": "float32",
    "hit_t": "float32", "hit_object": "int32", "hit_cos": "float32", "hit_reflectivity": "float32",
    "points": "vec3", "reflectivity": "float32", "truth": "int32", "probability": "float32", "returned": "int32",
}


class RayCaster:
    """Casts rays against static clutter and moving instanced meshes on one device.

    Args:
        meshes: object meshes as (vertices [V, 3], faces [F, 3]) in local units; an item's
            ``mesh`` indexes this list.
        static: optional (vertices [V, 3] world [m], faces [F, 3], reflectivity [F]).
        device: Warp device name; None = Warp's default.
    """

    def __init__(self, meshes, static=None, *, device=None):
        wp = init_warp()
        self.wp = wp
        self.device = resolve_device(device)
        from liswarm.kernels import raycast as kernels

        self.kernels = kernels
        self._meshes = [self._mesh(v, f) for v, f in meshes]
        ids = np.array([m.id for m in self._meshes], dtype=np.uint64)
        self.mesh_ids = wp.array(ids, dtype=wp.uint64, device=self.device)
        self.mesh_radius = np.array([np.linalg.norm(np.asarray(v, dtype=np.float64), axis=1).max() for v, _ in meshes])
        self._static = None
        self._static_refl = wp.zeros(1, dtype=wp.float32, device=self.device)
        if static is not None:
            v, f, r = static
            self._static = self._mesh(v, f)
            self._static_refl = wp.array(np.asarray(r, dtype=np.float32), dtype=wp.float32, device=self.device)
        self._items: dict = {}
        self._item_capacity = 0
        self._rays: dict = {}
        self._ray_capacity = 0
        self._bvh = None
        self._bvh_items = 0
        self._since_build = 0
        self.rebuild_every = 10  # frames between full BVH builds
        self.item_count = 0

    def _mesh(self, vertices, faces):
        wp = self.wp
        pts = wp.array(np.ascontiguousarray(vertices, dtype=np.float32), dtype=wp.vec3, device=self.device)
        idx = wp.array(np.ascontiguousarray(faces, dtype=np.int32).ravel(), dtype=wp.int32, device=self.device)
        return wp.Mesh(points=pts, indices=idx)

    def _grow(self, table: dict, spec: dict, capacity: int, need: int) -> int:
        if need <= capacity and table:
            return capacity
        capacity = grown_capacity(max(need, 16), capacity)
        wp = self.wp
        for name, dtype in spec.items():
            dtype = dtype[0] if isinstance(dtype, tuple) else dtype
            table[name] = wp.zeros(capacity, dtype=getattr(wp, dtype), device=self.device)
        return capacity

    def rays(self, count: int) -> dict:
        """Ray and result buffers with room for ``count`` rays (views of length ``count``)."""
        self._ray_capacity = self._grow(self._rays, _RAY_FIELDS, self._ray_capacity, count)
        return {k: v[:count] for k, v in self._rays.items()}

    def set_items(self, items: dict) -> None:
        """Uploads this frame's moving items and rebuilds the BVH over their swept boxes.

        Args:
            items: numpy arrays, one row per item: object [n], pos0/pos1 [n, 3] [m],
                rot0/rot1 [n, 4] quaternions (x, y, z, w), scale [n] [m per mesh unit],
                mesh [n], mesh_phases [n], flap_phase0 [n] [cycles], flap_hz [n],
                reflectivity [n]. Boxes come from the mesh radii.
        """
        n = int(len(items["object"]))
        self.item_count = n
        if n == 0:
            self._bvh = None
            return
        if self._bvh is not None and n > self._item_capacity:
            self._bvh = None  # the buffers it refers to are about to be replaced
        radius = self.mesh_radius[np.asarray(items["mesh"])] * np.asarray(items["scale"], dtype=np.float64)
        if "mesh_radius" in items:
            radius = np.asarray(items["mesh_radius"], dtype=np.float64) * np.asarray(items["scale"], dtype=np.float64)
        p0, p1 = np.asarray(items["pos0"], dtype=np.float64), np.asarray(items["pos1"], dtype=np.float64)
        full = dict(items)
        full["lower"] = np.minimum(p0, p1) - radius[:, None]
        full["upper"] = np.maximum(p0, p1) + radius[:, None]
        self._item_capacity = self._grow(self._items, _ITEM_FIELDS, self._item_capacity, n)
        wp = self.wp
        for name, (wdtype, npdtype, cols) in _ITEM_FIELDS.items():
            data = np.ascontiguousarray(full[name], dtype=npdtype)
            if cols:
                data = data.reshape(n, cols)
            src = wp.array(data, dtype=getattr(wp, wdtype), device="cpu")
            wp.copy(self._items[name], src, count=n)
        # refit keeps the tree's topology: cheap, and good while objects keep their neighbours;
        # rebuild every few frames (or when the item count changes) as the show re-forms
        if self._bvh is not None and n == self._bvh_items and self._since_build < self.rebuild_every:
            self._bvh.refit()
            self._since_build += 1
        else:
            self._bvh = wp.Bvh(self._items["lower"][:n], self._items["upper"][:n])
            self._bvh_items, self._since_build = n, 0

    def cast(self, rays: dict, *, frame_duration_s: float, max_range_m: float) -> None:
        """Fills rays' hit_t / hit_object / hit_cos / hit_reflectivity from their origins, directions, times."""
        wp = self.wp
        count = rays["origins"].shape[0]
        it = self._items if self._items else None
        if it is None:  # no items ever: still need arrays of the right types
            self._item_capacity = self._grow(self._items, _ITEM_FIELDS, self._item_capacity, 1)
            it = self._items
        wp.launch(
            self.kernels.cast_rays,
            dim=count,
            inputs=[
                rays["origins"], rays["directions"], rays["times"], float(max_range_m),
                self._static.id if self._static is not None else wp.uint64(0), int(self._static is not None),
                self._static_refl,
                self._bvh.id if self._bvh is not None else wp.uint64(0), int(self._bvh is not None),
                it["object"], it["pos0"], it["pos1"], it["rot0"], it["rot1"], it["scale"], it["mesh"],
                it["mesh_phases"], it["flap_phase0"], it["flap_hz"], it["reflectivity"],
                float(frame_duration_s), self.mesh_ids,
            ],
            outputs=[rays["hit_t"], rays["hit_object"], rays["hit_cos"], rays["hit_reflectivity"]],
            device=self.device,
        )
