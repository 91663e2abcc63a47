"""Meshes of the wider training world: multirotors, fixed-wing, VTOL and more birds (trimesh).

Opt-in: the default scenes never use these meshes. They are appended after the original meshes of
`liswarm.sim.meshes.build_library`, so the original meshes keep their indices and a default scene
is cast exactly as before. Every mesh has span 1 (largest horizontal extent), forward +x, up +z,
like the originals; the ray caster scales it per object.

Families (`FAMILIES`): ``quad``, ``hex``, ``octo`` (multirotors of 0.2-1.2 m: arms, motors, props,
optional prop guards, landing gear, light housings and a payload), ``fixed_wing`` and ``vtol``
(1-3 m: fuselage, wing, tail; a VTOL adds four lift rotors on booms and a pusher), and the birds
``bird_flap`` / ``bird_glide`` (0.2-2 m: the original species plus two large ones, flapping with
`FLAP_PHASES` meshes a cycle or gliding with wings held at a small dihedral).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from liswarm.sim.meshes import FLAP_PHASES, BirdSpecies, _box, _cylinder, bird_mesh

__all__ = ["FAMILIES", "LARGE_BIRDS", "AirframeVariant", "add_airframes", "family_of"]

DRONE_FAMILIES = {"quad": 4, "hex": 6, "octo": 8}
FAMILIES = {  # family: (class label "drone" / "bird", span range [m])
    "quad": ("drone", (0.2, 1.2)), "hex": ("drone", (0.4, 1.2)), "octo": ("drone", (0.5, 1.2)),
    "fixed_wing": ("drone", (1.0, 3.0)), "vtol": ("drone", (1.0, 3.0)),
    "bird_flap": ("bird", (0.2, 2.0)), "bird_glide": ("bird", (0.2, 2.0)),
}
# large soaring birds (the original species stop at a 1.5 m gull)
LARGE_BIRDS = (
    BirdSpecies("raptor", (1.0, 1.8), (2.0, 3.0), 0.32, 0.2, 25.0),
    BirdSpecies("heron", (1.5, 2.0), (2.0, 2.8), 0.45, 0.17, 30.0),
)


@dataclass(frozen=True)
class AirframeVariant:
    """One mesh (or flap cycle) of a family: first mesh index, meshes per cycle, span range [m]."""

    family: str
    mesh: int
    phases: int
    span_m: tuple[float, float]
    flap_hz: tuple[float, float] = (0.0, 0.0)


def _multirotor(arms: int, *, guards: bool, gear: bool, payload: bool, lights: bool):
    import trimesh

    arm, body, body_h = 0.30, 0.14 + 0.01 * arms, 0.06
    rotor_r = 0.9 * arm * np.sin(np.pi / arms)  # neighbouring props nearly touch
    parts = [_box((body, body, body_h))]
    parts.append(_box((body * 0.6, body * 0.5, body_h * 0.7), center=(0, 0, body_h * 0.8)))  # battery / lid
    for k in range(arms):
        ang = np.pi / arms + k * 2 * np.pi / arms
        tip = np.array([np.cos(ang), np.sin(ang), 0.0]) * arm
        rot = trimesh.transformations.rotation_matrix(ang, (0, 0, 1))
        parts.append(_box((arm, 0.022, 0.022), center=tip / 2, rotation=rot))
        parts.append(_cylinder(0.018, 0.035, tip + (0, 0, 0.02), sections=8))  # motor
        parts.append(_cylinder(rotor_r, 0.01, tip + (0, 0, 0.045)))  # prop disc
        if guards:
            ring = trimesh.creation.annulus(r_min=rotor_r, r_max=rotor_r + 0.012, height=0.03, sections=20)
            parts.append(ring.apply_translation(tip + (0, 0, 0.045)))
        if lights:
            parts.append(_cylinder(0.012, 0.02, tip + (0, 0, -0.02), sections=6))  # LED housing
    if gear:  # two skids on struts
        for side in (-1.0, 1.0):
            parts.append(_box((body * 1.8, 0.012, 0.012), center=(0, side * body * 0.7, -body_h / 2 - 0.12)))
            for fwd in (-1.0, 1.0):
                strut = (fwd * body * 0.5, side * body * 0.7, -body_h / 2 - 0.06)
                parts.append(_box((0.012, 0.012, 0.12), center=strut))
    if payload:  # a gimbal camera or a parcel under the body
        parts.append(_box((body * 0.5, body * 0.5, body * 0.4), center=(0, 0, -body_h / 2 - body * 0.25)))
    return trimesh.util.concatenate(parts)


def _fixed_wing(*, vtol: bool, rng: np.random.Generator):
    import trimesh

    length = rng.uniform(0.55, 0.8)  # fuselage length in spans
    chord = rng.uniform(0.12, 0.2)
    parts = [trimesh.creation.capsule(height=length * 0.8, radius=0.045, count=[10, 10])]
    parts[0].apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (0, 1, 0)))
    parts.append(_box((chord, 1.0, 0.02), center=(length * 0.05, 0, 0.03)))  # main wing
    tail_x = -length * 0.45
    parts.append(_box((chord * 0.6, 0.32, 0.012), center=(tail_x, 0, 0.02)))  # stabiliser
    parts.append(_box((chord * 0.6, 0.012, 0.12), center=(tail_x, 0, 0.08)))  # fin
    if vtol:
        for side in (-1.0, 1.0):  # booms with a lift rotor at each end
            y = side * 0.22
            parts.append(_box((length * 0.9, 0.02, 0.02), center=(0, y, 0.0)))
            for x in (length * 0.45, -length * 0.45):
                parts.append(_cylinder(0.02, 0.03, (x, y, 0.03), sections=8))
                parts.append(_cylinder(0.11, 0.008, (x, y, 0.05)))
        parts.append(_cylinder(0.07, 0.008, (-length * 0.42, 0, 0))
                     .apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (0, 1, 0))))
    return trimesh.util.concatenate(parts)


def _unit_span(mesh):
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    mesh.apply_scale(1.0 / float(np.ptp(mesh.vertices[:, :2], axis=0).max()))
    return mesh


def _glide(species: BirdSpecies):
    """Wings held flat with a few degrees of dihedral: one rigid mesh."""
    return bird_mesh(BirdSpecies(species.name, species.span_m, (0.0, 0.0), species.body_length, species.wing_chord,
                                 6.0), 0.25)


def add_airframes(meshes: list, bird_species) -> list[AirframeVariant]:
    """Appends every wider-world mesh to ``meshes`` (in place) and returns the variants.

    Args:
        meshes: the library's mesh list (the original meshes stay where they are).
        bird_species: the original `BirdSpecies` (their glide meshes are added too).
    """
    rng = np.random.default_rng(16)  # mesh shapes are fixed: the same library every run
    out = []

    def add(family, mesh, span, phases=1, flap_hz=(0.0, 0.0)):
        out.append(AirframeVariant(family, len(meshes), phases, span, flap_hz))
        meshes.extend(mesh if isinstance(mesh, list) else [_unit_span(mesh)])

    for family, arms in DRONE_FAMILIES.items():
        span = FAMILIES[family][1]
        for guards, gear, payload, lights in ((False, False, False, True), (True, False, False, False),
                                             (False, True, True, True), (False, True, False, False)):
            add(family, _multirotor(arms, guards=guards, gear=gear, payload=payload, lights=lights), span)
    for k in range(2):
        add("fixed_wing", _fixed_wing(vtol=False, rng=rng), FAMILIES["fixed_wing"][1])
        add("vtol", _fixed_wing(vtol=True, rng=rng), FAMILIES["vtol"][1])
    for sp in tuple(bird_species) + LARGE_BIRDS:
        add("bird_flap", [bird_mesh(sp, (k + 0.5) / FLAP_PHASES) for k in range(FLAP_PHASES)], sp.span_m,
            phases=FLAP_PHASES, flap_hz=sp.flap_hz)
        add("bird_glide", _glide(sp), sp.span_m)
    return out


def family_of(variants, mesh_index: int) -> str:
    """The family of the variant whose meshes hold ``mesh_index`` ("" when none)."""
    for v in variants:
        if v.mesh <= mesh_index < v.mesh + v.phases:
            return v.family
    return ""
