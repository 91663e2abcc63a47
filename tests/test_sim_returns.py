"""The return model: points per drone fall with range as P = S^k/(1+S^k), S = ρ·cosθ·share·(R/r)²."""

from __future__ import annotations

import numpy as np

from liswarm.sim import SensorConfig, TargetSpec, simulate_targets


def _counts(sim, samples):
    hits = returned = 0
    prob_sum = var_sum = 0.0
    raws = []
    for i in range(sim.frame_count):
        raw = sim.render(i, raw=True)
        beam_hit = (raw["hit_object"].reshape(-1, samples) == 0).any(1)
        p = raw["probability"][beam_hit]
        hits += int(beam_hit.sum())
        returned += int((raw["returned"].astype(bool) & (raw["truth"] == 0)).sum())
        prob_sum += float(p.sum())
        var_sum += float((p * (1 - p)).sum())
        raws.append(raw)
    return hits, returned, prob_sum, var_sum, raws


def test_returns_per_drone_fall_with_range_as_modelled(device):
    sensor = SensorConfig(pitch_deg=0.0, position=(0.0, 0.0, 0.0), false_return_rate=0.0)
    k = sensor.beam_samples
    fractions, points = [], []
    for r in (50.0, 160.0, 290.0):
        target = TargetSpec(kind="drone", span_m=0.6, position=(r, 0.0, 0.0), reflectivity=60.0)
        sim = simulate_targets([target], seconds=0.4, sensor=sensor, seed=3, device=device)
        hits, returned, prob_sum, var_sum, raws = _counts(sim, k)
        assert hits > 100  # the target sits in the dense rosette centre
        # returns are Bernoulli draws with the modelled probability
        assert abs(returned - prob_sum) <= 4 * np.sqrt(var_sum) + 2
        fractions.append(returned / hits)
        points.append(returned)
        # independent recomputation of the probability of beams fully on the target
        for raw in raws[:2]:
            obj = raw["hit_object"].reshape(-1, k)
            full = (obj == 0).all(1)
            t = raw["hit_t"].reshape(-1, k)[full]
            j = t.argmin(1)
            rows = np.arange(len(j))
            cos = raw["hit_cos"].reshape(-1, k)[full][rows, j]
            refl = raw["hit_reflectivity"].reshape(-1, k)[full][rows, j]
            s = refl / 100.0 * cos * (sensor.reference_range_m / t[rows, j]) ** 2
            want = s ** sensor.detection_steepness / (1 + s ** sensor.detection_steepness)
            np.testing.assert_allclose(raw["probability"][full], want, rtol=1e-3, atol=1e-5)
    assert fractions[0] > 0.9 > fractions[1] > fractions[2]
    assert fractions[2] < 0.2  # far drones give few points
    assert points[0] > points[1] > points[2]


def test_nothing_returns_beyond_max_range(device):
    sensor = SensorConfig(pitch_deg=0.0, position=(0.0, 0.0, 0.0), max_range_m=120.0, reference_range_m=5000.0)
    sim = simulate_targets([TargetSpec(kind="drone", span_m=0.6, position=(150.0, 0.0, 0.0), reflectivity=200.0)],
                           seconds=0.2, sensor=sensor, device=device)
    for frame in sim.frames():
        assert not (frame.truth == 0).any()
        assert np.linalg.norm(frame.points, axis=1).max() <= 120.0 + 0.2


def test_reflectivity_does_not_separate_drones_from_birds():
    from liswarm.sim import ScenarioConfig, simulate

    sim = simulate(ScenarioConfig(drones=400, birds=400, seconds=0.1, clutter=False, faults={}))
    kind, refl = sim.objects["kind"], sim.objects["reflectivity"]
    d, b = refl[kind == "drone"], refl[kind == "bird"]
    assert d.mean() > b.mean()
    # overlapping distributions: a large share of birds is brighter than many drones
    assert (b > np.percentile(d, 25)).mean() > 0.2
