"""The moving objects of a scenario: their table (kind, size, mesh, reflectivity) and motion.

Object ids: drones first (0..D-1, the show plan's order), then birds, then debris. `Motion`
gives every object's pose at any time, vectorised over objects (numpy), so a frame costs
two calls (its start and end) whatever the drone count.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from liswarm.sim.faults import apply_fault, axis_angle_quat, debris_state, quat_mul
from liswarm.sim.meshes import BIRD_SPECIES, DRONE_MODELS, FLAP_PHASES

__all__ = [
    "LinearGroup", "Motion", "ObjectTable", "bird_flocks", "bird_table", "drone_table", "object_table", "yaw_quats",
]

DRONE_REFLECTIVITY = (45.0, 15.0, 8.0, 120.0)  # mean, sd, min, max (Livox 0-255 scale)
BIRD_REFLECTIVITY = (32.0, 12.0, 5.0, 100.0)  # overlaps the drones': reflectivity alone cannot separate them
DEBRIS_REFLECTIVITY = 50.0


def _reflectivity(rng, n, params):
    mean, sd, lo, hi = params
    return np.clip(rng.normal(mean, sd, n), lo, hi)


def yaw_quats(yaw) -> np.ndarray:
    """Quaternions (x, y, z, w) of rotations about +z by ``yaw`` [rad], [n, 4]."""
    yaw = np.asarray(yaw, dtype=np.float64)
    q = np.zeros(yaw.shape + (4,))
    q[..., 2], q[..., 3] = np.sin(yaw / 2), np.cos(yaw / 2)
    return q


@dataclass
class ObjectTable:
    """One row per object (numpy arrays): what it is and how it looks."""

    object_id: np.ndarray  # int64
    kind: np.ndarray  # str: drone / bird / debris
    span_m: np.ndarray  # float64 [m]
    reflectivity: np.ndarray  # float64, Livox 0-255
    mesh: np.ndarray  # int32, first mesh index in the library
    mesh_phases: np.ndarray  # int32, meshes per flap cycle (1 = rigid)
    flap_hz: np.ndarray  # float64
    flap_phase0: np.ndarray  # float64, flap phase at t = 0 [cycles]
    yaw: np.ndarray  # float64, heading of drones / debris [rad]
    species: np.ndarray  # str: drone model or bird species

    @property
    def count(self) -> int:
        return int(self.object_id.size)

    def public(self) -> dict:
        """The columns callers see (Simulation.objects)."""
        return {"object_id": self.object_id, "kind": self.kind, "span_m": self.span_m,
                "reflectivity": self.reflectivity, "species": self.species}

    @staticmethod
    def concat(tables) -> ObjectTable:
        fields = ObjectTable.__dataclass_fields__
        return ObjectTable(**{f: np.concatenate([getattr(t, f) for t in tables]) for f in fields})


def object_table(kind, n, *, first_id, span, refl, mesh, phases=1, flap_hz=None, flap_phase0=None, yaw=None,
                 species=None) -> ObjectTable:
    """Rows ``first_id``.. of one kind; scalars broadcast."""
    return ObjectTable(
        object_id=np.arange(first_id, first_id + n, dtype=np.int64),
        kind=np.full(n, kind, dtype="<U6"),
        span_m=np.asarray(span, dtype=np.float64),
        reflectivity=np.asarray(refl, dtype=np.float64),
        mesh=np.asarray(mesh, dtype=np.int32).reshape(-1) * np.ones(n, dtype=np.int32),
        mesh_phases=np.full(n, phases, dtype=np.int32),
        flap_hz=np.zeros(n) if flap_hz is None else np.asarray(flap_hz, dtype=np.float64),
        flap_phase0=np.zeros(n) if flap_phase0 is None else np.asarray(flap_phase0, dtype=np.float64),
        yaw=np.zeros(n) if yaw is None else np.asarray(yaw, dtype=np.float64),
        species=np.full(n, "", dtype="<U8") if species is None else np.asarray(species, dtype="<U8"),
    )


def drone_table(n, rng, library, *, first_id=0, spans=None, reflectivity=None) -> ObjectTable:
    """Drones of random model and span (0.25-0.6 m) and heading."""
    models = rng.integers(0, len(DRONE_MODELS), n)
    span = rng.uniform(0.25, 0.6, n) if spans is None else np.asarray(spans, dtype=np.float64)
    refl = _reflectivity(rng, n, DRONE_REFLECTIVITY) if reflectivity is None else np.asarray(reflectivity, np.float64)
    mesh = np.array([library.drone[(DRONE_MODELS[m], False)] for m in models], dtype=np.int32)
    return object_table("drone", n, first_id=first_id, span=span, refl=refl, mesh=mesh,
                  yaw=rng.uniform(-np.pi, np.pi, n), species=np.array(DRONE_MODELS)[models] if n else [])


def bird_table(n, rng, library, *, first_id, species_index=None, spans=None, reflectivity=None) -> ObjectTable:
    """Birds: species (span range, flap frequency), flap phase."""
    sp = rng.integers(0, len(BIRD_SPECIES), n) if species_index is None else np.asarray(species_index)
    lo = np.array([BIRD_SPECIES[s].span_m[0] for s in sp])
    hi = np.array([BIRD_SPECIES[s].span_m[1] for s in sp])
    span = rng.uniform(lo, hi) if spans is None else np.asarray(spans, dtype=np.float64)
    flo = np.array([BIRD_SPECIES[s].flap_hz[0] for s in sp])
    fhi = np.array([BIRD_SPECIES[s].flap_hz[1] for s in sp])
    refl = _reflectivity(rng, n, BIRD_REFLECTIVITY) if reflectivity is None else np.asarray(reflectivity, np.float64)
    mesh = np.array([library.bird[BIRD_SPECIES[s].name] for s in sp], dtype=np.int32)
    return object_table("bird", n, first_id=first_id, span=span, refl=refl, mesh=mesh, phases=FLAP_PHASES,
                  flap_hz=rng.uniform(flo, fhi), flap_phase0=rng.uniform(0, 1, n),
                  species=np.array([BIRD_SPECIES[s].name for s in sp]) if n else [])


@dataclass
class LinearGroup:
    """Objects on straight lines with a little wander (birds, single targets)."""

    index: np.ndarray  # object indices
    p0: np.ndarray  # position at t = 0 [m], [m, 3]
    v: np.ndarray  # velocity [m/s], [m, 3]
    wander_m: np.ndarray  # [m, 3]
    wander_hz: np.ndarray  # [m]
    wander_phase: np.ndarray  # [m, 3]

    def positions(self, t):
        w = np.sin(2 * np.pi * self.wander_hz[:, None] * t + self.wander_phase)
        return self.p0 + self.v * t + self.wander_m * w


def bird_flocks(n, rng, sensor, *, seconds, distance_m=(60.0, 230.0)) -> LinearGroup:
    """Flocks of 3-9 birds that cross the field of view, each near a random time."""
    rot = sensor.rotation
    half = math.radians(sensor.fov_deg / 2)
    p0, v = np.zeros((n, 3)), np.zeros((n, 3))
    start = 0
    while start < n:
        size = int(min(n - start, rng.integers(3, 10)))
        t_cross = rng.uniform(0.25, 0.75) * seconds
        rng_m = rng.uniform(*distance_m)
        ang, rad = rng.uniform(0, 2 * np.pi), half * 0.6 * math.sqrt(rng.uniform())
        local = np.array([math.cos(rad), math.sin(rad) * math.cos(ang), math.sin(rad) * math.sin(ang)])
        centre = np.asarray(sensor.position) + rng_m * (rot @ local)
        right = rot @ np.array([0.0, -1.0, 0.0])
        heading = right * rng.choice([-1.0, 1.0])
        turn = rng.uniform(-0.5, 0.5)
        c, s = math.cos(turn), math.sin(turn)
        heading = np.array([c * heading[0] - s * heading[1], s * heading[0] + c * heading[1], 0.0])
        speed = rng.uniform(6.0, 14.0)
        vel = heading / np.linalg.norm(heading) * speed + np.array([0, 0, rng.uniform(-0.5, 0.5)])
        scale = math.sqrt(size / 5.0)
        offsets = rng.uniform(-1, 1, (size, 3)) * np.array([5.0, 5.0, 2.0]) * scale
        sl = slice(start, start + size)
        v[sl] = vel + rng.normal(0, 0.2, (size, 3))
        p0[sl] = centre + offsets - v[sl] * t_cross
        start += size
    return LinearGroup(index=np.arange(n), p0=p0, v=v, wander_m=rng.uniform(0.2, 0.8, (n, 3)) * np.array([1, 1, 0.5]),
                       wander_hz=rng.uniform(0.2, 0.5, n), wander_phase=rng.uniform(0, 2 * np.pi, (n, 3)))


class Motion:
    """Poses of every object at any time.

    Args:
        objects: the ObjectTable.
        plan: ShowPlan of the drones (objects 0..D-1) or None.
        faults: FaultMotion list of the drones.
        linear: LinearGroup list (birds, targets) with object indices.
        missing_rotor_mesh: {intact drone mesh: three-rotor mesh}.
        debris_mesh: mesh index of the debris.
    """

    def __init__(self, objects: ObjectTable, *, plan=None, faults=(), linear=(), missing_rotor_mesh=None):
        self.objects = objects
        self.plan = plan
        self.faults = list(faults)
        self.linear = list(linear)
        self.missing_rotor_mesh = missing_rotor_mesh or {}
        self._yaw_q = yaw_quats(objects.yaw)
        self._debris = {f.debris_id: f for f in self.faults if f.debris_id >= 0}
        self._cache = None
        self._debris_axis = {k: np.array([1.0, 0.3, 0.0]) / np.linalg.norm([1.0, 0.3, 0.0]) for k in self._debris}

    def state(self, t: float, *, mesh_time: float | None = None):
        """(positions [n, 3] [m], quaternions [n, 4], active bool [n], mesh int32 [n]) at time t [s].

        ``mesh_time`` picks the meshes at another time (a frame's middle); default t. The last
        result is cached: consecutive frames share their boundary time.
        """
        key = (float(t), None if mesh_time is None else float(mesh_time))
        if self._cache is not None and self._cache[0] == key:
            return tuple(a.copy() for a in self._cache[1])
        out = self._state(float(t), float(t) if mesh_time is None else float(mesh_time))
        self._cache = (key, out)
        return tuple(a.copy() for a in out)

    def _state(self, t: float, mesh_time: float):
        n = self.objects.count
        pos = np.zeros((n, 3))
        quat = self._yaw_q.copy()
        active = np.ones(n, dtype=bool)
        mesh = self.objects.mesh.copy()
        if self.plan is not None and self.plan.drone_count:
            d = self.plan.drone_count
            pos[:d] = self.plan.positions(t)
            for f in self.faults:
                apply_fault(f, t, pos, quat)
                if f.kind == "propeller" and mesh_time >= f.time_s:
                    mesh[f.drone] = self.missing_rotor_mesh.get(int(mesh[f.drone]), mesh[f.drone])
        for g in self.linear:
            pos[g.index] = g.positions(t)
            v = g.v
            moving = np.linalg.norm(v[:, :2], axis=1) > 1e-6
            if moving.any():
                quat[g.index[moving]] = yaw_quats(np.arctan2(v[moving, 1], v[moving, 0]))
        for oid, f in self._debris.items():
            p, on = debris_state(f, t)
            pos[oid], active[oid] = p, on
            if on:
                quat[oid] = quat_mul(axis_angle_quat(self._debris_axis[oid], 7.0 * (t - f.time_s)), quat[f.drone])
        return pos, quat, active, mesh

    def positions(self, t: float) -> np.ndarray:
        return self.state(t)[0]
