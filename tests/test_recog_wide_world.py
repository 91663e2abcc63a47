"""The wider training world: its draws, reflectivity modes, thinning and occlusion."""

from __future__ import annotations

import numpy as np

from liswarm.recognition.wide_world import wide_scene
from liswarm.sim.airframes import FAMILIES


def test_wide_scenes_draw_every_sensor_and_family_in_view():
    rng = np.random.default_rng(3)
    sensors, families = set(), set()
    for _ in range(12):
        w = wide_scene(rng, 8, 0.3)
        sensors.add(w.sensor)
        families.update(w.family.tolist())
        # every object starts in the pattern's field of view, within the ranges drawn
        start = w.sim.positions_at(np.arange(8), 0.0)
        assert w.sim.in_view(start).mean() >= 0.75
        rng_m = np.linalg.norm(start - np.asarray(w.sim.sensor.position), axis=1)
        assert rng_m.min() >= 1.0 and rng_m.max() <= 301.0
        assert 0.02 <= w.sim.sensor.range_noise_m <= 0.05
        for kind, fam, span in zip(w.kinds, w.family, w.span):
            label, (lo, hi) = FAMILIES[fam]
            assert (label == "bird") == bool(kind) and lo * 0.9 - 1e-6 <= span <= hi * 1.1 + 1e-6
    assert sensors == {"rosette18", "avia", "tele15", "mid360"}
    assert {"quad", "hex", "octo", "fixed_wing", "vtol", "bird_flap", "bird_glide"} <= families


def test_reflectivity_modes_thinning_and_occlusion():
    rng = np.random.default_rng(5)
    w = wide_scene(rng, 4, 0.2, sensors=("avia",))
    w.occlusion = {"scale": 2.0, "keep": 1.0, "seed": 1}
    w.reflectivity_mode = "present"
    full = list(w.frames())
    w.reflectivity_mode = "absent"
    assert all(np.isnan(f.reflectivity).all() for f in w.frames())
    w.reflectivity_mode = "rescaled"
    for a, b in zip(full, w.frames()):
        assert np.array_equal(b.reflectivity, np.clip(np.round(a.reflectivity * 2.0), 0, 255))
    # a plane through object 0's centroid removes the points on one side, in every frame
    w.reflectivity_mode, w.occlusion[0] = "present", np.array([0.0, 1.0, 0.0])
    for a, b in zip(full, w.frames()):
        pa = a.points[a.truth == 0]
        if len(pa) > 1:
            kept = ((pa - pa.mean(axis=0)) @ np.array([0.0, 1.0, 0.0]) <= 0).sum()
            assert (b.truth == 0).sum() == kept
    w.occlusion = {"scale": 1.0, "keep": 0.25, "seed": 1}
    kept = sum(f.point_count for f in w.frames()) / sum(f.point_count for f in full)
    assert 0.2 < kept < 0.3
