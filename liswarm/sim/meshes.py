"""Procedural meshes of drones, birds and debris (trimesh), in local units of one span.

Every mesh is built with span 1 (its largest horizontal extent) and scaled per object in
the ray caster, so one mesh serves every size. Local frame: forward +x, left +y, up +z,
origin at the body centre. Birds come as ``FLAP_PHASES`` meshes per species, one per wing
phase; the kernel picks the one of the ray's own time, so wings flap within a frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["BIRD_SPECIES", "DRONE_MODELS", "FLAP_PHASES", "MeshLibrary", "build_library"]

FLAP_PHASES = 8


@dataclass(frozen=True)
class BirdSpecies:
    name: str
    span_m: tuple[float, float]  # wing span range [m]
    flap_hz: tuple[float, float]
    body_length: float  # in spans
    wing_chord: float  # in spans
    flap_amplitude_deg: float


BIRD_SPECIES = (
    BirdSpecies("sparrow", (0.2, 0.35), (9.0, 13.0), 0.55, 0.22, 50.0),
    BirdSpecies("pigeon", (0.5, 0.75), (5.0, 7.0), 0.45, 0.2, 40.0),
    BirdSpecies("gull", (1.0, 1.5), (2.5, 3.5), 0.35, 0.14, 30.0),
)
DRONE_MODELS = ("x-frame", "compact")  # quadcopter shapes; each also comes without one rotor


def _box(extents, center=(0, 0, 0), rotation=None):
    import trimesh

    m = trimesh.creation.box(extents=extents)
    if rotation is not None:
        m.apply_transform(rotation)
    m.apply_translation(center)
    return m


def _cylinder(radius, height, center, sections=16):
    import trimesh

    m = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
    m.apply_translation(center)
    return m


def _drone_raw(model: str, missing_rotor: bool):
    import trimesh

    if model == "x-frame":
        arm, body, body_h, rotor_r, rotor_h = 0.30, 0.16, 0.07, 0.115, 0.012
    else:  # compact: big body, short arms, prop guards as thicker rotor discs
        arm, body, body_h, rotor_r, rotor_h = 0.22, 0.24, 0.10, 0.12, 0.025
    parts = [_box((body, body, body_h))]
    parts.append(trimesh.creation.icosphere(subdivisions=1, radius=body * 0.3).apply_translation((0, 0, -body_h * 0.6)))
    for k in range(4):
        ang = np.pi / 4 + k * np.pi / 2
        tip = np.array([np.cos(ang), np.sin(ang), 0.0]) * arm
        rot = trimesh.transformations.rotation_matrix(ang, (0, 0, 1))
        parts.append(_box((arm, 0.025, 0.02), center=tip / 2, rotation=rot))  # arm
        parts.append(_cylinder(0.015, 0.03, tip + (0, 0, 0.02), sections=8))  # motor
        if not (missing_rotor and k == 0):
            parts.append(_cylinder(rotor_r, rotor_h, tip + (0, 0, 0.04)))
        parts.append(_cylinder(0.006, 0.08, tip * 0.45 + (0, 0, -body_h / 2 - 0.04), sections=6))  # leg
    return trimesh.util.concatenate(parts)


def _drone_extent(model: str) -> float:
    return float(np.ptp(_drone_raw(model, False).vertices[:, :2], axis=0).max())


def drone_mesh(model: str, *, missing_rotor: bool = False):
    """A quadcopter: body, 4 arms, 4 rotor discs, 4 motors, 4 legs, an LED dome; span 1.

    With ``missing_rotor`` rotor 0 (front left) is gone, scaled as the intact drone.
    """
    mesh = _drone_raw(model, missing_rotor)
    mesh.apply_scale(1.0 / _drone_extent(model))
    return mesh


def debris_mesh():
    """A torn-off x-frame rotor with its motor and an arm stub, in x-frame drone span units."""
    import trimesh

    raw = trimesh.util.concatenate(
        [_cylinder(0.115, 0.012, (0, 0, 0.02)), _cylinder(0.015, 0.03, (0, 0, 0), sections=8),
         _box((0.08, 0.025, 0.02), center=(-0.04, 0, 0))]
    )
    raw.apply_scale(1.0 / _drone_extent("x-frame"))
    return raw


def bird_mesh(species: BirdSpecies, phase: float):
    """A bird at wing phase ``phase`` (cycles, 0-1): body, head, tail, two wings; span 1 when flat."""
    import trimesh

    L, chord = species.body_length, species.wing_chord
    body = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    body.apply_scale((L / 2, L * 0.16, L * 0.14))
    head = trimesh.creation.icosphere(subdivisions=1, radius=L * 0.09).apply_translation((L * 0.5, 0, L * 0.04))
    tail = _box((L * 0.3, L * 0.22, 0.008), center=(-L * 0.6, 0, 0))
    parts = [body, head, tail]
    angle = np.radians(species.flap_amplitude_deg) * np.sin(2 * np.pi * phase)
    half = 0.5 - L * 0.1
    for side in (1.0, -1.0):
        wing = _box((chord, half, 0.01), center=(0, side * half / 2, 0))
        # taper: shrink the chord towards the tip
        v = wing.vertices
        tipward = np.abs(v[:, 1]) / half
        v[:, 0] *= 1.0 - 0.5 * tipward
        wing.vertices = v
        rot = trimesh.transformations.rotation_matrix(side * angle, (1, 0, 0))
        wing.apply_transform(rot)
        wing.apply_translation((0, side * L * 0.1, L * 0.05))
        parts.append(wing)
    mesh = trimesh.util.concatenate(parts)
    # span 1 with flat wings: scale by the flat-wing extent so the body does not shrink mid-flap
    mesh.apply_scale(1.0 / (2 * (half + L * 0.1)))
    return mesh


@dataclass
class MeshLibrary:
    """All object meshes in one list; an object refers to a mesh by index.

    Attributes:
        meshes: trimesh meshes in local units.
        drone: {(model, missing_rotor): index}.
        bird: {species name: first index}; FLAP_PHASES consecutive meshes per species.
        debris: index of the torn-off rotor.
        airframes: the wider training world's `liswarm.sim.airframes.AirframeVariant` list; their
            meshes come after all of the above, which keep their indices.
    """

    meshes: list
    drone: dict
    bird: dict
    debris: int
    airframes: list = field(default_factory=list)


def build_library(*, airframes: bool = False) -> MeshLibrary:
    """Builds every mesh once (a few thousand triangles in all).

    With ``airframes`` the wider training world's meshes (`liswarm.sim.airframes`) are appended
    (about 45k triangles, 2 s): only scenes of that world need them.
    """
    meshes, drone, bird = [], {}, {}
    for model in DRONE_MODELS:
        for missing in (False, True):
            drone[(model, missing)] = len(meshes)
            meshes.append(drone_mesh(model, missing_rotor=missing))
    for sp in BIRD_SPECIES:
        bird[sp.name] = len(meshes)
        meshes.extend(bird_mesh(sp, (k + 0.5) / FLAP_PHASES) for k in range(FLAP_PHASES))
    debris = len(meshes)
    meshes.append(debris_mesh())
    variants = []
    if airframes:
        from liswarm.sim.airframes import add_airframes

        variants = add_airframes(meshes, BIRD_SPECIES)
    return MeshLibrary(meshes=meshes, drone=drone, bird=bird, debris=debris, airframes=variants)
