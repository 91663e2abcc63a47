"""Fault events from tracks: a drone falls, drifts, freezes, vanishes, or splits (loses a part).

A fault detector's ``update`` runs once per frame on the tracker's output (a `TrackFrame`) and
reports each drone's fault once; `make_fault_detector` builds the one that fits: a
`PlanFaultDetector` with a show plan, a `MotionFaultDetector` without. Far drones return a
point only every few frames, so a track coasts most of the time: every test decides on
detections (a track's ``measurement`` of the frame), never on the filter's coasting prediction,
and waits for as many detections as the kind needs to be told from noise.

With a show plan (``plan.positions(t) -> [drones, 3]``; liswarm/tracking/plan_faults.py),
the strongest cue at low point rates:

- A detection within the gate (``plan_gate_sigma``·``noise_m``) of a planned slot is *on* it. A
  track is tied to a planned drone by ``plan_tie_hits`` consecutive detections on its slot over
  ``plan_tie_s``, and re-tied when they land on another slot (within ``drift_reclaim_m``: an
  identity change, not a fault). A track seen off every slot before it was tied (a bird, a part,
  a faulty drone) never ties. A detection off every slot is evidence: the tied track's run of them
  since it was last on its slot is fitted, with one onset τ and the slot's last sighting, to
- fall: ``fall_detections`` where the planned state at τ, falling at g, puts them (height within
  half the gate) after a descent of at least the gate;
- freeze: ``freeze_detections`` where the slot was at τ, while the slot moved ``freeze_lag_m`` on;
- drift: ``drift_detections`` on a steady drift u·(t - τ) off the slot (|u| at most
  ``drift_max_speed_mps``), or ``sustain_frames`` detections ``drift_m`` or more off it.
- A fault also shows in detections of other, new tracks (a falling drone outruns its track): the
  detections off every slot of the last ``evidence_window_s`` are tried as a fall of a slot
  above them silent since, as a steady drift of a slot silent since, or, while the slot's drone
  is still seen, as a part falling off it (split: ``split_detections``, sinking between every
  two sightings, at most ``split_drop_m`` below). Detections that stay put (clutter), of birds
  (parts only), or of a drone already reported faulty (followed from its report on) are no
  evidence.
- vanish: a slot that was seen at its usual rate, silent so long that the gap is improbable
  (``vanish_miss_probability``), while ``vanish_seen_share`` of the slots next to it on the
  sensor's image, on every side, were seen meanwhile, something else was seen where it should
  be, and no planned drone stands in front of it (``vanish_frames`` 0: no vanish events).

Without a plan (liswarm/tracking/motion_faults.py), tests read the tracks' own motion (settled
tracks with ``settle_hits`` detections, not tentative, not birds), each condition held for
``sustain_frames`` frames with a detection:

- fall: sinking faster than ``fall_speed_mps``, or a least-squares fit of the raw detections'
  heights to "steady motion, then accelerating down from an onset in the last ``fall_window_s``"
  finds at least ``fall_accel_mps2`` at ``fall_sigma`` standard errors, while the track sinks.
- drift: moved ``drift_m`` further than its neighbours within ``drift_window_s`` while those moved
  alike (a formation holding or moving as one).
- freeze: stopped (speed over the last second) for ``freeze_s`` while its neighbours move (a lone
  track: stopped after moving).
- vanish: a confirmed track missed ``vanish_frames`` frames (or deleted) while most of its
  neighbours are still seen, so the region is in view.
- split: a new track born within ``split_radius_m`` of a confirmed one that then moves
  ``split_min_separation_m`` away from it within ``split_window_s``.
"""

from __future__ import annotations

from liswarm.config import FaultConfig
from liswarm.tracking.fault_detector import FAULT_KINDS, FaultDetector, FaultEvent
from liswarm.tracking.motion_faults import MotionFaultDetector
from liswarm.tracking.plan_faults import PlanFaultDetector

__all__ = ["FAULT_KINDS", "FaultDetector", "FaultEvent", "MotionFaultDetector", "PlanFaultDetector",
           "make_fault_detector"]


def make_fault_detector(config: FaultConfig | None = None, *, plan=None) -> FaultDetector:
    """The fault detector for a run: against ``plan`` when there is one, else on the tracks' motion.

    Args:
        config: thresholds (default: `FaultConfig()`).
        plan: optional show plan with ``positions(t_s) -> [drones, 3]`` [m].
    """
    if plan is not None:
        return PlanFaultDetector.from_config(config, plan=plan)
    return MotionFaultDetector.from_config(config)
