"""Per planned drone conformance of a run with a plan: drones.csv, the strip chart, fault events by drone.

Frame f has time t (the recording's clock; the plan is read on it, `liswarm.plans.clock`). For a
planned drone in frame f:

- **in view**: its planned position at t lies in the sensor's field of view and range: the
  simulator's definition (`liswarm.sim.sensor_in_view`), a cone of the [sensor] model's full
  angle about the boresight of the [sensor] pose, within the model's range (`VIEW_MODELS`).
- **seen**: a detection lies within the plan gate (``faults.plan_gate_sigma · faults.noise_m``)
  of its planned position at the detection's time, the drone's slot being the detection's
  nearest one; or a track tied to it (`PlanFaultDetector.tied_slots`) has a detection this frame.
- **deviation** of a seen frame [m]: the distance from its planned position at the detection time
  to its tied track's detection (the drone itself, even far off its slot), else to its nearest
  gated detection.
- **deviating** frame: seen with a deviation of at least `DEVIATING_M` (0.5 m: the issue's fault onset).

drones.csv, one row per planned drone (plan order):

- ``name``: the plan's drone name.
- ``frames_in_view``, ``frames_seen``: frames in view / seen (a drone seen outside the nominal
  view still counts as seen).
- ``seen_share``: frames_seen / frames_in_view (empty when never in view).
- ``median_deviation_m``, ``max_deviation_m``: over its seen frames (empty: never seen).
- ``last_seen_s``: time of its last seen frame [s] (empty: never).
- ``status`` at the end of the run, the first that holds: ``fault`` (a fault event was reported
  for it), ``not_seen`` (never seen, or in view during the run's last `END_WINDOW_S` without being
  seen then), ``deviating`` (the median deviation of its seen frames in that window is at least
  `DEVIATING_M`), ``ok``.
- ``first_fault_s``, ``fault_kind``: time [s] and kind of the first fault event for it (empty: none).

A fault event is the drone's when the detector marks the drone faulty in the event's frame: the
drone tied to the event's track if it is one of those, else the newly marked drone nearest the
event's position.
"""

from __future__ import annotations

import math

import numpy as np

from liswarm.tables import CsvTable

__all__ = ["DEVIATING_M", "DRONE_COLUMNS", "DRONE_STATUSES", "END_WINDOW_S", "STRIP_STATES", "VIEW_MODELS",
           "PlanConformance"]

DEVIATING_M = 0.5
END_WINDOW_S = 10.0
DRONE_COLUMNS = ("name", "frames_in_view", "frames_seen", "seen_share", "median_deviation_m", "max_deviation_m",
                 "last_seen_s", "status", "first_fault_s", "fault_kind")
DRONE_STATUSES = ("ok", "deviating", "not_seen", "fault")
# strip chart codes per drone and frame
STRIP_STATES = ("out of view", "in view, not seen", "seen", "deviating", "fault")
# full cone angle [deg] and range [m] per [sensor] model (rosette18: the simulator's sensor; mid360
# sees all around, its field of view taken as the sphere of its range)
VIEW_MODELS = {"rosette18": (18.0, 300.0), "avia": (70.4, 450.0), "tele15": (14.5, 500.0), "mid360": (360.0, 70.0)}


def _rotation(sensor) -> np.ndarray:
    from liswarm.plans.pose import SensorPose

    return SensorPose(0.0, 0.0, 0.0, sensor.yaw_deg, sensor.pitch_deg, sensor.roll_deg).rotation()


class PlanConformance:
    """Collects, frame by frame, what was seen of each planned drone.

    Args:
        plan: the plan on the recording's clock (``positions(t)``, ``velocities(t)``, ``drone_names``).
        config: the run's `liswarm.config.Config` ([sensor] model and pose, the plan gate).
    """

    def __init__(self, plan, config):
        self.plan = plan
        self.names = np.asarray(plan.drone_names, dtype=object)
        self.count = len(self.names)
        self.gate_m = float(config.faults.plan_gate_sigma * config.faults.noise_m)
        fov_deg, self.range_m = VIEW_MODELS[config.sensor.model]
        self.cos_half = math.cos(math.radians(min(fov_deg, 360.0) / 2.0))
        self.origin = np.asarray(config.sensor.position, np.float64)
        self.boresight = _rotation(config.sensor)[:, 0]
        self.times: list[float] = []
        self.states: list[np.ndarray] = []  # uint8 [drones] per frame (STRIP_STATES index)
        self.deviations: list[np.ndarray] = []  # float32 [drones] per frame (NaN: not seen)
        self.in_view: list[np.ndarray] = []
        self.fault_s = np.full(self.count, np.nan)
        self.fault_kind = np.full(self.count, "", dtype=object)
        self._marked = np.zeros(self.count, bool)
        self.events: list[dict] = []  # every fault event with the drone it concerns ("" when none)

    def view(self, positions: np.ndarray) -> np.ndarray:
        """Whether planned positions [n, 3] lie in the field of view and range, bool [n]."""
        rel = positions - self.origin
        rng = np.linalg.norm(rel, axis=1)
        cos = (rel @ self.boresight) / np.maximum(rng, 1e-9)
        return (cos >= self.cos_half - 1e-12) & (rng <= self.range_m)

    def update(self, result) -> np.ndarray:
        """Takes one `FrameResult`; returns the plan name of each track of ``result.track_frame.reported()``
        ("" where untied), object [n]."""
        t, d, tf = result.time_s, result.detections, result.track_frame
        P = np.asarray(self.plan.positions(t), np.float64)
        V = np.asarray(self.plan.velocities(t), np.float64)
        deviation = np.full(self.count, np.inf)
        if len(d.position) and self.count:
            from scipy.spatial import cKDTree

            q = np.asarray(d.position, np.float64)
            _, slot = cKDTree(P).query(q)
            dist = np.linalg.norm(P[slot] + V[slot] * (np.asarray(d.time_s) - t)[:, None] - q, axis=1)
            ok = dist <= self.gate_m
            np.minimum.at(deviation, slot[ok], dist[ok])
        slots = result.plan_slots if result.plan_slots is not None else np.full(len(tf.track_id), -1)
        measured = (tf.misses == 0) & np.isfinite(tf.measurement[:, 0]) & (slots >= 0)
        if measured.any():
            s, m = slots[measured], tf.measurement[measured].astype(np.float64)
            mt = np.where(np.isfinite(tf.measurement_time[measured]), tf.measurement_time[measured], t)
            tied = np.full(self.count, np.inf)
            np.minimum.at(tied, s, np.linalg.norm(P[s] + V[s] * (mt - t)[:, None] - m, axis=1))
            deviation = np.where(np.isfinite(tied), tied, deviation)
        self._note_faults(result, slots, P)
        seen = np.isfinite(deviation)
        view = self.view(P)
        state = np.where(seen, np.where(deviation >= DEVIATING_M, 3, 2), np.where(view, 1, 0)).astype(np.uint8)
        state[self.fault_s <= t] = 4
        self.times.append(float(t))
        self.states.append(state)
        self.deviations.append(np.where(seen, deviation, np.nan).astype(np.float32))
        self.in_view.append(view)
        return self._names_of_reported(tf, slots)

    def _names_of_reported(self, tf, slots: np.ndarray) -> np.ndarray:
        from liswarm.tracking.track_frame import TENTATIVE

        s = slots[tf.state != TENTATIVE]
        return np.where(s >= 0, self.names[np.maximum(s, 0)] if self.count else "", "").astype(object)

    def _note_faults(self, result, slots: np.ndarray, P: np.ndarray) -> None:
        """Gives each of the frame's fault events its drone (module docstring)."""
        if not result.faults:
            return
        marked = result.faulty_slots if result.faulty_slots is not None else np.zeros(self.count, bool)
        new = set(np.flatnonzero(marked & ~self._marked).tolist())
        self._marked |= marked
        tied = dict(zip(result.track_frame.track_id.tolist(), slots.tolist()))
        for ev in result.faults:
            slot = tied.get(ev.track_id, -1)
            if slot not in new and new:
                where = np.array([ev.x, ev.y, ev.z])
                slot = min(new, key=lambda k: float(np.linalg.norm(P[k] - where)))
            new.discard(slot)
            name = str(self.names[slot]) if slot >= 0 else ""
            if slot >= 0 and not np.isfinite(self.fault_s[slot]):
                self.fault_s[slot], self.fault_kind[slot] = ev.time_s, ev.kind
            self.events.append({"time_s": ev.time_s, "drone": name, "kind": ev.kind, "track_id": ev.track_id,
                                "detail": ev.detail})

    # ------------------------------------------------------------------ results
    def strip(self) -> tuple[np.ndarray, np.ndarray]:
        """Frame times [F] and the state code of every drone and frame, uint8 [drones, F] (`STRIP_STATES`)."""
        if not self.states:
            return np.zeros(0), np.zeros((self.count, 0), np.uint8)
        return np.asarray(self.times), np.stack(self.states, axis=1)

    def table(self) -> dict[str, np.ndarray]:
        """drones.csv's columns (module docstring)."""
        n, times = self.count, np.asarray(self.times)
        if not self.states:
            dev, view = np.full((n, 0), np.nan), np.zeros((n, 0), bool)
        else:
            dev, view = np.stack(self.deviations, axis=1).astype(np.float64), np.stack(self.in_view, axis=1)
        seen = np.isfinite(dev)
        frames_seen, frames_in_view = seen.sum(axis=1), view.sum(axis=1)
        end = times >= (times[-1] - END_WINDOW_S) if len(times) else np.zeros(0, bool)
        with np.errstate(invalid="ignore", divide="ignore"):
            import warnings

            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                median = np.nanmedian(dev, axis=1) if dev.shape[1] else np.full(n, np.nan)
                worst = np.nanmax(dev, axis=1) if dev.shape[1] else np.full(n, np.nan)
                end_median = np.nanmedian(dev[:, end], axis=1) if end.any() else np.full(n, np.nan)
            share = np.where(frames_in_view > 0, frames_seen / np.maximum(frames_in_view, 1), np.nan)
        last = np.full(n, np.nan)
        any_seen = seen.any(axis=1)
        if len(times):
            last[any_seen] = times[seen.shape[1] - 1 - np.argmax(seen[any_seen, ::-1], axis=1)]
        unseen_end = (view[:, end].any(axis=1) & ~seen[:, end].any(axis=1)) if end.any() else np.zeros(n, bool)
        status = np.where(np.isfinite(self.fault_s), "fault",
                          np.where(~any_seen | unseen_end, "not_seen",
                                   np.where(end_median >= DEVIATING_M, "deviating", "ok"))).astype(object)
        return {"name": self.names, "frames_in_view": frames_in_view, "frames_seen": frames_seen, "seen_share": share,
                "median_deviation_m": median, "max_deviation_m": worst, "last_seen_s": last, "status": status,
                "first_fault_s": self.fault_s, "fault_kind": self.fault_kind}

    def write(self, path) -> dict[str, int]:
        """Writes drones.csv (NaN as empty cells); returns the drones per status (`DRONE_STATUSES`)."""
        table = self.table()
        cells = {k: _blank_nan(v) for k, v in table.items()}
        with CsvTable(path, DRONE_COLUMNS) as csv:
            if self.count:
                csv.append(**cells)
        return {s: int(np.sum(table["status"] == s)) for s in DRONE_STATUSES}


def _blank_nan(values: np.ndarray) -> np.ndarray:
    v = np.asarray(values)
    if v.dtype.kind != "f":
        return v
    out = v.astype(object)
    out[~np.isfinite(v)] = ""
    return out
