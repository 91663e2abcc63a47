"""Scan patterns of the simulated LiDAR, selectable by name: where each beam points, and when.

``rosette18`` is the simulator's original sensor: an 18° circular Risley-pair rosette cast by the
Warp kernel ``generate_rosette_beams`` (kernels/raycast.py), unchanged, so a seed gives the same
scene as before these patterns existed. The other patterns are generated here on the host (numpy;
a frame is at most 24k beams x a few sub-rays) and copied into the same ray buffers:

- ``avia``: Livox Avia, non-repetitive rosette over 70.4° (horizontal) x 77.2° (vertical),
  240,000 points/s (first return). FOV and point rate: datasheet values as quoted in issue 16.
  Beam divergence 0.03° (h) x 0.28° (v) and range random error 2 cm (1σ at 20 m): the Livox
  Avia datasheet; the same figures are printed for the Livox HAP (user manual, table 1.2.1), which
  shares the optics. Detection range 190 m at 10 % reflectivity (Avia datasheet).
- ``tele15``: Livox Tele-15, non-repetitive pattern over 14.5° x 16.2°, 240,000 points/s (datasheet
  values as quoted in issue 16). Range random error 2 cm (1σ at 20 m) and beam divergence
  0.02° (h) x 0.12° (v): Tele-15 datasheet values as recalled, not re-checked here. Detection
  range 320 m at 10 % reflectivity (datasheet, as recalled); our range cap stays 300 m.
- ``mid360``: Livox Mid-360, 360° x 59° (-7° ... +52° elevation), 200,000 points/s (datasheet values
  as quoted in issue 16). Range random error 2 cm (1σ at 10 m) and detection range 40 m at 10 %
  reflectivity: Mid-360 user manual's specification table (as recalled). Its beam divergence was
  not found in a source at hand: the Avia's figure is used and marked as an assumption.

What is *not* from a datasheet: the prism rates of the rosettes (the vendor does not publish them;
ours are incommensurate so the pattern does not repeat between frames, as the real ones do not),
the single emitter per pattern (the real heads fire several lasers; only the point rate matters
for the returns a target gets) and the spin and nod rates of the Mid-360 model. The detection
model's reference range follows from a datasheet's "R at 10 % reflectivity": the kernel's signal
(ρ/100)·(R_ref/r)² is 1 (a 50 % detection) at that range for ρ = 10, so R_ref = R·√10.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from liswarm.errors import InputError

__all__ = ["DEFAULT_PATTERN", "PATTERNS", "ScanPattern", "fill_rays", "in_view", "local_directions", "pattern",
           "sensor_for"]

DEFAULT_PATTERN = "rosette18"


@dataclass(frozen=True)
class ScanPattern:
    """One sensor model's scan and optics.

    Attributes:
        name: the model name (`PATTERNS` key).
        kind: "rosette" (Risley pair over an ellipse) or "spin" (360° head nodding in elevation).
        fov_h_deg, fov_v_deg: full field of view, horizontal and vertical [deg].
        elevation_deg: (low, high) elevation of a spinning head [deg]; None for a rosette.
        points_per_s: beams fired per second.
        divergence_mrad: full beam divergence (horizontal, vertical) [mrad].
        range_noise_m: range random error, 1σ [m].
        reference_range_m: the detection model's R_ref [m] (see the module docstring).
        rates_hz: the two prism rates of a rosette, or (spin, nod) rates of a spinning head [Hz].
    """

    name: str
    kind: str
    fov_h_deg: float
    fov_v_deg: float
    elevation_deg: tuple[float, float] | None
    points_per_s: int
    divergence_mrad: tuple[float, float]
    range_noise_m: float
    reference_range_m: float
    rates_hz: tuple[float, float]


_DEG_MRAD = math.pi / 180.0 * 1000.0
PATTERNS = {
    # the original sensor: its values are SensorConfig's defaults (a circular 2 mrad beam)
    "rosette18": ScanPattern("rosette18", "rosette", 18.0, 18.0, None, 240_000, (2.0, 2.0), 0.02, 550.0,
                             (231.3, -167.9)),
    "avia": ScanPattern("avia", "rosette", 70.4, 77.2, None, 240_000, (0.03 * _DEG_MRAD, 0.28 * _DEG_MRAD), 0.02,
                        190.0 * math.sqrt(10.0), (173.7, -131.3)),
    "tele15": ScanPattern("tele15", "rosette", 14.5, 16.2, None, 240_000, (0.02 * _DEG_MRAD, 0.12 * _DEG_MRAD), 0.02,
                          320.0 * math.sqrt(10.0), (211.9, -157.1)),
    "mid360": ScanPattern("mid360", "spin", 360.0, 59.0, (-7.0, 52.0), 200_000, (0.03 * _DEG_MRAD, 0.28 * _DEG_MRAD),
                          0.02, 40.0 * math.sqrt(10.0), (10.0, 1731.7)),
}


def pattern(name: str) -> ScanPattern:
    """The `ScanPattern` called ``name`` (InputError naming the valid ones otherwise)."""
    if name not in PATTERNS:
        raise InputError(f"sensor model: unknown {name!r} (valid: {', '.join(PATTERNS)})")
    return PATTERNS[name]


def sensor_for(name: str = DEFAULT_PATTERN, **overrides):
    """A `SensorConfig` with the datasheet values of model ``name``; ``overrides`` win.

    ``sensor_for("rosette18")`` is ``SensorConfig()`` exactly (today's sensor).
    """
    from liswarm.sim.config import SensorConfig

    p = pattern(name)
    if name == DEFAULT_PATTERN:
        return SensorConfig(**overrides)
    values = dict(model=name, points_per_s=p.points_per_s, beam_divergence_mrad=max(p.divergence_mrad),
                  range_noise_m=p.range_noise_m, reference_range_m=p.reference_range_m,
                  fov_deg=min(p.fov_v_deg, 120.0), prism_hz=p.rates_hz)
    if p.kind == "spin":
        values["pitch_deg"] = 0.0  # a spinning head sits level
    values.update(overrides)
    return SensorConfig(**values)


def local_directions(p: ScanPattern, times_s: np.ndarray, *, divergence_mrad: float = 0.0, samples: int = 1,
                     turn: np.ndarray | None = None) -> np.ndarray:
    """Beam directions in the sensor frame (+x boresight, +y left, +z up), float64 [n·samples, 3].

    Args:
        p: the pattern.
        times_s: firing time of each beam since the scene start [s], shape [n].
        divergence_mrad: full divergence of the beam's larger axis [mrad]; the footprint is an
            ellipse with the pattern's aspect ratio, covered by ``samples`` sub-rays on a
            golden-angle spiral (as the rosette kernel does), turned by ``turn`` [n] (cycles).
        samples: sub-rays per beam.
    """
    t = np.asarray(times_s, np.float64)
    w0, w1 = 2 * math.pi * p.rates_hz[0], 2 * math.pi * p.rates_hz[1]
    if p.kind == "rosette":
        # Risley pair: two rotating unit deflections; their mean lies in the unit disc, stretched
        # to the FOV ellipse (azimuth, elevation)
        a, b = np.fmod(w0 * t, 2 * math.pi), np.fmod(w1 * t, 2 * math.pi)
        az = 0.5 * (np.cos(a) + np.cos(b)) * math.radians(p.fov_h_deg / 2)
        el = 0.5 * (np.sin(a) + np.sin(b)) * math.radians(p.fov_v_deg / 2)
    else:
        # spinning head: azimuth turns at rates_hz[0]; elevation nods non-repetitively between
        # the limits (two incommensurate sines, their mean in [-1, 1])
        lo, hi = (math.radians(v) for v in p.elevation_deg)
        az = np.fmod(w0 * t, 2 * math.pi)
        nod = 0.5 * (np.sin(np.fmod(w1 * t, 2 * math.pi)) + np.sin(np.fmod(w1 * 0.618034 * t, 2 * math.pi)))
        el = lo + (hi - lo) * 0.5 * (1.0 + nod)
    az, el = np.repeat(az, samples), np.repeat(el, samples)
    if divergence_mrad > 0:
        k = np.tile(np.arange(samples), len(t))
        turn = np.zeros(len(t)) if turn is None else np.asarray(turn, np.float64)
        rad = np.sqrt((k + 0.5) / samples)
        ang = 2 * math.pi * (np.repeat(turn, samples) + 0.618034 * k)
        half_v = divergence_mrad * 1e-3 / 2
        half_h = half_v * p.divergence_mrad[0] / max(p.divergence_mrad[1], 1e-12)
        az = az + half_h * rad * np.cos(ang) / np.maximum(np.cos(el), 1e-6)
        el = el + half_v * rad * np.sin(ang)
    ce = np.cos(el)
    return np.stack([ce * np.cos(az), ce * np.sin(az), np.sin(el)], axis=1)


def fill_rays(sensor, rays: dict, *, t0: float, beams: int, samples: int, seed: int) -> None:
    """Writes origins, directions and times (after the frame start) of one frame's sub-rays.

    Args:
        sensor: the SensorConfig (its ``model`` must not be rosette18, which the kernel casts).
        rays: the ray caster's buffers (`RayCaster.rays`), length beams·samples.
        t0: the frame start [s]; beams fire every 1/points_per_s from it.
        seed: seed of the footprint turns.
    """
    import warp as wp

    p = pattern(sensor.model)
    local_t = np.arange(beams, dtype=np.float64) / sensor.points_per_s
    turn = np.random.default_rng(seed).random(beams)
    local = local_directions(p, t0 + local_t, divergence_mrad=sensor.beam_divergence_mrad, samples=samples, turn=turn)
    world = local @ sensor.rotation.T
    n = beams * samples
    host = {
        "origins": np.broadcast_to(np.asarray(sensor.position, np.float32), (n, 3)),
        "directions": world.astype(np.float32),
        "times": np.repeat(local_t, samples).astype(np.float32),
    }
    for name, data in host.items():
        dtype = wp.float32 if name == "times" else wp.vec3
        wp.copy(rays[name], wp.array(np.ascontiguousarray(data), dtype=dtype, device="cpu"), count=n)


def in_view(sensor, positions) -> np.ndarray:
    """Whether each position [n, 3] [m] lies in a non-rosette18 sensor's field of view and range."""
    p = pattern(sensor.model)
    rel = (np.asarray(positions, np.float64).reshape(-1, 3) - np.asarray(sensor.position)) @ sensor.rotation
    rng = np.linalg.norm(rel, axis=1)
    el = np.arcsin(np.clip(rel[:, 2] / np.maximum(rng, 1e-9), -1, 1))
    az = np.arctan2(rel[:, 1], rel[:, 0])
    if p.kind == "spin":
        lo, hi = (math.radians(v) for v in p.elevation_deg)
        inside = (el >= lo) & (el <= hi)
    else:
        inside = (az / math.radians(p.fov_h_deg / 2)) ** 2 + (el / math.radians(p.fov_v_deg / 2)) ** 2 <= 1.0
        inside &= rel[:, 0] > 0
    return inside & (rng <= sensor.max_range_m)
