"""Static clutter: ground with relief, a ridge behind the show, trees, buildings and poles.

Everything is one world-space triangle mesh (trimesh primitives) with a reflectivity per
face; it is placed in front of the sensor (along its yaw) so the lower beams of the field
of view see tree tops, roofs, poles and the ridge, as at a real show site.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["ClutterScene", "Ground", "build_clutter"]


@dataclass
class Ground:
    """Ground height z(x, y) [m]: gentle relief plus a ridge ``ridge_m`` away along ``yaw``."""

    origin: tuple[float, float]  # sensor x, y [m]
    yaw_rad: float
    phase: tuple[float, float] = (0.0, 0.0)
    relief_m: float = 1.2
    ridge_m: float = 270.0
    ridge_height_m: float = 28.0

    def height(self, x, y):
        x = np.asarray(x, dtype=np.float64) - self.origin[0]
        y = np.asarray(y, dtype=np.float64) - self.origin[1]
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        along, cross = c * x + s * y, -s * x + c * y
        relief = self.relief_m * np.sin(along / 31.0 + self.phase[0]) * np.sin(cross / 43.0 + self.phase[1])
        ridge = self.ridge_height_m / (1.0 + np.exp(-(along - self.ridge_m) / 12.0))
        return relief + ridge


@dataclass
class ClutterScene:
    """The static mesh: vertices [V, 3] float32 [m], faces [F, 3] int32, reflectivity [F] float32."""

    vertices: np.ndarray
    faces: np.ndarray
    reflectivity: np.ndarray
    ground: Ground


def _ground_mesh(ground: Ground, rng, *, along=(-20.0, 340.0), cross=(-140.0, 140.0), cell=5.0):
    a = np.arange(along[0], along[1] + cell, cell)
    c = np.arange(cross[0], cross[1] + cell, cell)
    aa, cc = np.meshgrid(a, c, indexing="ij")
    cy, sy = math.cos(ground.yaw_rad), math.sin(ground.yaw_rad)
    x = ground.origin[0] + cy * aa - sy * cc
    y = ground.origin[1] + sy * aa + cy * cc
    z = ground.height(x, y)
    verts = np.stack([x, y, z], -1).reshape(-1, 3)
    na, nc = aa.shape
    idx = np.arange(na * nc).reshape(na, nc)
    v00, v01, v10, v11 = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([v00, v10, v11], 1), np.stack([v00, v11, v01], 1)])
    cell_refl = rng.uniform(12.0, 35.0, size=len(v00))
    return verts, faces, np.concatenate([cell_refl, cell_refl])


def build_clutter(sensor, rng: np.random.Generator) -> ClutterScene:
    """Ground, ridge, trees, buildings and poles in front of ``sensor`` (a SensorConfig)."""
    import trimesh

    yaw = math.radians(sensor.yaw_deg)
    ground = Ground(origin=(sensor.position[0], sensor.position[1]), yaw_rad=yaw,
                    phase=tuple(rng.uniform(0, 2 * np.pi, 2)))
    cy, sy = math.cos(yaw), math.sin(yaw)

    def world(along, cross):
        return sensor.position[0] + cy * along - sy * cross, sensor.position[1] + sy * along + cy * cross

    parts: list[tuple[trimesh.Trimesh, float]] = []

    def place(mesh, along, cross, refl, spin=0.0):
        x, y = world(along, cross)
        mesh.apply_transform(trimesh.transformations.rotation_matrix(yaw + spin, (0, 0, 1)))
        mesh.apply_translation((x, y, float(ground.height(x, y)) - 0.3))  # sink a little: no gap under it
        parts.append((mesh, refl))

    half_tan = math.tan(math.radians(sensor.fov_deg / 2 + 4.0))
    for _ in range(14):  # trees: trunk + crown
        along = rng.uniform(40.0, 170.0)
        cross = rng.uniform(-1, 1) * along * half_tan
        height = rng.uniform(7.0, 14.0)
        crown_r = rng.uniform(1.8, 3.5)
        trunk = trimesh.creation.cylinder(radius=rng.uniform(0.15, 0.35), height=height - crown_r, sections=8)
        trunk.apply_translation((0, 0, (height - crown_r) / 2))
        crown = trimesh.creation.icosphere(subdivisions=2, radius=crown_r)
        crown.apply_scale((1.0, 1.0, rng.uniform(1.0, 1.6)))
        crown.apply_translation((0, 0, height - crown_r))
        place(trunk, along, cross, rng.uniform(20.0, 35.0))
        place(crown, along, cross, rng.uniform(15.0, 40.0))
    for _ in range(3):  # buildings
        along = rng.uniform(80.0, 140.0)
        cross = rng.uniform(-1, 1) * along * half_tan
        ext = (rng.uniform(8.0, 15.0), rng.uniform(10.0, 20.0), rng.uniform(8.0, 15.0))
        box = trimesh.creation.box(extents=ext)
        box.apply_translation((0, 0, ext[2] / 2))
        place(box, along, cross, rng.uniform(30.0, 80.0), spin=rng.uniform(-0.4, 0.4))
    for _ in range(5):  # poles with a cross-arm
        along = rng.uniform(30.0, 120.0)
        cross = rng.uniform(-1, 1) * along * half_tan
        h = rng.uniform(9.0, 14.0)
        pole = trimesh.creation.cylinder(radius=0.15, height=h, sections=8)
        pole.apply_translation((0, 0, h / 2))
        arm = trimesh.creation.box(extents=(0.15, 2.4, 0.15))
        arm.apply_translation((0, 0, h - 0.6))
        place(trimesh.util.concatenate([pole, arm]), along, cross, rng.uniform(40.0, 60.0))

    verts, faces, refl = _ground_mesh(ground, rng)
    all_v, all_f, all_r = [verts], [faces], [refl]
    offset = len(verts)
    for mesh, r in parts:
        all_v.append(np.asarray(mesh.vertices))
        all_f.append(np.asarray(mesh.faces) + offset)
        all_r.append(np.full(len(mesh.faces), r))
        offset += len(mesh.vertices)
    return ClutterScene(
        vertices=np.concatenate(all_v).astype(np.float32),
        faces=np.concatenate(all_f).astype(np.int32),
        reflectivity=np.concatenate(all_r).astype(np.float32),
        ground=ground,
    )
