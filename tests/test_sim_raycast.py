"""Warp ray casting of the simulator against trimesh's ray–triangle intersector, and the rosette."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from liswarm.sim import SensorConfig, simulate_targets
from liswarm.sim.raycast import RayCaster


def _random_meshes(rng):
    meshes = [
        trimesh.creation.icosphere(subdivisions=2, radius=0.5),
        trimesh.creation.box(extents=(1.0, 0.6, 0.3)),
        trimesh.creation.cylinder(radius=0.4, height=0.8, sections=12),
        trimesh.convex.convex_hull(rng.normal(size=(30, 3)) * 0.4),
    ]
    return meshes


def _nlerp(q0, q1, a):
    q1 = np.where((q0 * q1).sum(-1, keepdims=True) < 0, -q1, q1)
    q = (1 - a)[:, None] * q0 + a[:, None] * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _posed(meshes, items, a):
    pos = (1 - a)[:, None] * items["pos0"] + a[:, None] * items["pos1"]
    rot = Rotation.from_quat(_nlerp(items["rot0"], items["rot1"], a))
    out = []
    for k in range(len(items["object"])):
        m = meshes[items["mesh"][k]].copy()
        m.vertices = rot[k].apply(m.vertices * items["scale"][k]) + pos[k]
        out.append((m, int(items["object"][k])))
    return out


def _reference(meshes, static, items, origins, dirs, times, duration):
    """Closest hit per ray with trimesh, posing every item at each ray's own time."""
    count = len(origins)
    best_t = np.full(count, np.inf)
    best_obj = np.full(count, -2)
    best_cos = np.zeros(count)
    moving = not (np.array_equal(items["pos0"], items["pos1"]) and np.array_equal(items["rot0"], items["rot1"]))
    # rays sharing a pose are cast together: all of them when nothing moves, one by one otherwise
    groups = [np.arange(count)] if not moving else [np.array([r]) for r in range(count)]
    for rays in groups:
        a = np.full(len(items["object"]), np.clip(times[rays[0]] / duration, 0, 1))
        world = _posed(meshes, items, a) + ([(static, -1)] if static is not None else [])
        for m, oid in world:
            loc, idx_ray, idx_tri = trimesh.ray.ray_triangle.RayMeshIntersector(m).intersects_location(
                origins[rays], dirs[rays], multiple_hits=True)
            for p, i, tri in zip(loc, idx_ray, idx_tri):
                r = rays[i]
                t = float(np.dot(p - origins[r], dirs[r]))
                if 0 < t < best_t[r]:
                    best_t[r], best_obj[r] = t, oid
                    best_cos[r] = abs(float(np.dot(m.face_normals[tri], dirs[r])))
    return best_t, best_obj, best_cos


@pytest.mark.parametrize("moving", [False, True])
def test_cast_rays_matches_trimesh(device, moving):
    rng = np.random.default_rng(7 + moving)
    meshes = _random_meshes(rng)
    static = trimesh.util.concatenate([
        trimesh.creation.box(extents=(40, 40, 1)).apply_translation((0, 0, -3)),
        trimesh.creation.icosphere(subdivisions=1, radius=2.0).apply_translation((6, 3, 0)),
    ])
    n = 12
    pos0 = rng.uniform(-5, 5, (n, 3))
    vel = rng.normal(0, 8, (n, 3)) if moving else np.zeros((n, 3))
    duration = 0.1
    rot0 = Rotation.random(n, random_state=1).as_quat()
    spin = Rotation.from_rotvec(rng.normal(0, 0.5, (n, 3)) * moving)
    rot1 = (spin * Rotation.from_quat(rot0)).as_quat()
    items = {
        "object": np.arange(n) + 100, "pos0": pos0, "pos1": pos0 + vel * duration, "rot0": rot0, "rot1": rot1,
        "scale": rng.uniform(0.5, 2.0, n), "mesh": rng.integers(0, len(meshes), n),
        "mesh_phases": np.ones(n), "flap_phase0": np.zeros(n), "flap_hz": np.zeros(n),
        "reflectivity": rng.uniform(10, 90, n),
    }
    caster = RayCaster([(m.vertices, m.faces) for m in meshes], (static.vertices, static.faces,
                       np.full(len(static.faces), 20.0)), device=device)
    caster.set_items(items)
    count = 120 if moving else 400
    origins = rng.uniform(-1, 1, (count, 3)) + np.array([0.0, 0.0, 25.0])
    aim = pos0[rng.integers(0, n, count)] + rng.normal(0, 0.6, (count, 3))
    dirs = aim - origins
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    times = rng.uniform(0, duration, count)
    rays = caster.rays(count)
    wp = caster.wp
    rays["origins"].assign(wp.array(origins.astype(np.float32), dtype=wp.vec3, device="cpu"))
    rays["directions"].assign(wp.array(dirs.astype(np.float32), dtype=wp.vec3, device="cpu"))
    rays["times"].assign(wp.array(times.astype(np.float32), dtype=wp.float32, device="cpu"))
    caster.cast(rays, frame_duration_s=duration, max_range_m=1000.0)
    got_t, got_obj = rays["hit_t"].numpy(), rays["hit_object"].numpy()
    got_cos = rays["hit_cos"].numpy()

    ref_t, ref_obj, ref_cos = _reference(meshes, static, items, origins, dirs, times, duration)
    hit = ref_obj >= 0
    assert hit.sum() > count * 0.3  # most rays really reach a moving object
    assert (ref_obj == -1).sum() > 5  # and some the static mesh
    agree = got_obj == ref_obj
    assert agree.mean() >= 0.98, f"{(~agree).sum()} rays disagree"
    both = agree & (ref_obj != -2)
    np.testing.assert_allclose(got_t[both], ref_t[both], rtol=1e-4, atol=1e-3)
    assert (np.abs(got_cos[both] - ref_cos[both]) < 1e-3).mean() > 0.97
    miss = agree & (ref_obj == -2)
    assert np.all(got_t[miss] == np.float32(1000.0))


def _beam_directions(sim, frames):
    raws = [sim.render(i, raw=True) for i in range(frames)]
    return raws


def test_rosette_matches_formula_and_stays_in_fov(device):
    sensor = SensorConfig(beam_divergence_mrad=0.0, beam_samples=1, pitch_deg=7.0, yaw_deg=30.0)
    sim = simulate_targets([], seconds=0.3, sensor=sensor, device=device)
    raws = _beam_directions(sim, 3)
    per_frame = sensor.points_per_s / sensor.frame_rate_hz
    rot = sensor.rotation
    for i, raw in enumerate(raws):
        assert len(raw["beam_times"]) == per_frame
        t = i * sim.frame_period_s + np.arange(per_frame) / sensor.points_per_s
        np.testing.assert_allclose(raw["beam_times"], t - i * sim.frame_period_s, atol=1e-7)
        # independent formula: two rotating deflections of fov/4 each, rotated into the world
        delta = math.radians(sensor.fov_deg) / 4
        w = 2 * np.pi * np.array(sensor.prism_hz)
        dy = delta * (np.cos(w[0] * t) + np.cos(w[1] * t))
        dz = delta * (np.sin(w[0] * t) + np.sin(w[1] * t))
        th = np.hypot(dy, dz)
        s = np.where(th > 0, np.sin(th) / np.maximum(th, 1e-12), 1.0)
        local = np.stack([np.cos(th), s * dy, s * dz], 1)
        np.testing.assert_allclose(raw["directions"], local @ rot.T, atol=2e-4)
        ang = np.degrees(np.arccos(np.clip(raw["directions"] @ rot[:, 0], -1, 1)))
        assert ang.max() <= sensor.fov_deg / 2 + 1e-3
        np.testing.assert_allclose(raw["origins"], np.broadcast_to(sensor.position, raw["origins"].shape), atol=1e-5)
    assert np.abs(raws[0]["directions"] - raws[1]["directions"]).max() > 0.01  # non-repetitive


def test_rosette_covers_fov_in_one_second(device):
    sensor = SensorConfig()
    sim = simulate_targets([], seconds=1.0, sensor=sensor, device=device)
    rot = sensor.rotation
    dirs = np.concatenate([sim.render(i, raw=True)["directions"] for i in range(sim.frame_count)])
    assert len(dirs) == sensor.points_per_s * sensor.beam_samples
    local = dirs @ rot
    ay = np.degrees(np.arctan2(local[:, 1], local[:, 0]))
    az = np.degrees(np.arctan2(local[:, 2], local[:, 0]))
    cell = 0.5  # deg
    half = sensor.fov_deg / 2
    edges = np.arange(-half, half + cell, cell)
    hist, _, _ = np.histogram2d(ay, az, bins=[edges, edges])
    cy = 0.5 * (edges[:-1] + edges[1:])
    gy, gz = np.meshgrid(cy, cy, indexing="ij")
    inside = np.hypot(gy, gz) < 0.95 * half
    assert (hist[inside] > 0).mean() > 0.97
    assert np.hypot(ay, az).max() <= half + 0.2  # divergence reaches a little past the edge
