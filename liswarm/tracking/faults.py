"""Fault events from tracks: a drone falls, drifts, freezes, vanishes, or splits (loses a part).

`FaultDetector.update` runs once per frame on the tracker's output and reports each drone's
fault once. Far drones return a point only every few frames, so a track coasts most of the time:
every test decides on detections (a track's ``measurement`` of the frame), never on the filter's
coasting prediction, and waits for as many detections as the kind needs to be told from noise.

With a show plan (``plan.positions(t) -> [drones, 3]``), the strongest cue at low point rates:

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

Without a plan, tests read the tracks' own motion (settled tracks with ``settle_hits``
detections, not tentative, not birds), each condition held for ``sustain_frames`` frames with
a detection:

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

from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from liswarm.config import FaultConfig
from liswarm.errors import InputError

__all__ = ["FAULT_KINDS", "FaultDetector", "FaultEvent"]

FAULT_KINDS = ("fall", "drift", "freeze", "vanish", "split")
G = 9.81  # [m/s²]
_HISTORY = 40  # frames of state kept per track (covers drift_window_s = 3 s at up to 13 Hz)
_RUN = 8  # off-plan detections kept per track
_NEIGHBOURS = 8
_SPLIT_GROWTH_M = 0.25  # a part must have moved at least this much further from its parent
_SPEED_WINDOW_S = 1.0  # speed over this window tells "stopped" from "moving" (no plan)
_SETTLE_S = 1.0  # a filter needs about this long after birth before its velocity is trustworthy
_ONSET_STEP_S = 0.02  # grid of fault onsets tried by the plan fits
_SIGHTINGS_S = 30.0  # detections kept to tell whether a silent slot's line of sight is open


@dataclass(frozen=True)
class FaultEvent:
    """One detected fault.

    Attributes:
        time_s: frame time at which it was reported [s].
        track_id: the track it concerns (for split: the new track, the part).
        kind: "fall" | "drift" | "freeze" | "vanish" | "split".
        x, y, z: the track's position when reported [m].
        detail: one line of evidence (speeds, distances, related track or plan drone).
    """

    time_s: float
    track_id: int
    kind: str
    x: float
    y: float
    z: float
    detail: str = ""


class FaultDetector:
    """Watches tracks frame by frame and raises fault events.

    Args:
        config: thresholds (`liswarm.config.FaultConfig`).
        plan: optional show plan with ``positions(t_s) -> [drones, 3]`` and ``drone_ids``.
    """

    def __init__(self, config: FaultConfig | None = None, *, plan=None):
        self.config = config if config is not None else FaultConfig()
        if plan is not None and not callable(getattr(plan, "positions", None)):
            raise InputError(f"faults: plan must have positions(t_s) -> [drones, 3], got {type(plan).__name__}")
        self.plan = plan
        self.events: list[FaultEvent] = []
        self._slot: dict[int, int] = {}  # track id -> row of the per-track state below
        self._free: list[int] = []
        self._grow(256)
        self._frame = 0
        self._prev: dict | None = None  # last frame's tracks (to see deletions)
        self._slots = None if plan is None else _PlanSlots(self)

    # ------------------------------------------------------------------ public
    def update(self, tracks, time_s: float) -> list[FaultEvent]:
        """Checks one frame of tracks; returns the events raised in it.

        Args:
            tracks: the tracker's list of `Track` for this frame (a `TrackList` is read through
                its ``arrays`` without touching the objects), or the dict `Tracker.step` returns.
            time_s: the frame time [s].
        """
        t = float(time_s)
        a = _as_arrays(tracks)
        if "measurement" not in a:  # plain Track objects without raw detections: the filter state stands in
            a = {**a, "measurement": np.where((a["misses"] == 0)[:, None], a["position"], np.nan)}
        if "measurement_time" not in a:
            a = {**a, "measurement_time": np.where(a["misses"] == 0, t, np.nan)}
        gone = self._gone(a)
        events = [] if self._slots is not None or self.config.vanish_frames <= 0 else self._deleted(a, gone, t)
        rows = self._rows(a, t)
        self._record(a, rows, t)
        self._frame += 1
        if self._slots is not None:
            events += self._slots.update(a, rows, t)
        else:
            events += self._free_checks(a, rows, t)
        self._release(gone)
        self._prev = {"track_id": a["track_id"], "state": a["state"], "misses": a["misses"],
                      "position": a["position"], "label": a["label"], "hits": a["hits"], "age": a["age"],
                      "rows": rows}
        self.events += events
        return events

    def table(self) -> dict[str, np.ndarray]:
        """All events so far as the columns of faults.csv."""
        ev = self.events
        return {
            "time_s": np.array([e.time_s for e in ev], np.float64),
            "track_id": np.array([e.track_id for e in ev], np.int64),
            "kind": np.array([e.kind for e in ev], "<U6"),
            "x": np.array([e.x for e in ev], np.float64),
            "y": np.array([e.y for e in ev], np.float64),
            "z": np.array([e.z for e in ev], np.float64),
            "detail": np.array([e.detail for e in ev], dtype=object),
        }

    # --------------------------------------------------------------- per track
    def _grow(self, capacity: int) -> None:
        old = getattr(self, "_capacity", 0)

        def grown(array, fill, shape=()):
            new = np.full((capacity, *shape), fill, dtype=np.asarray(fill).dtype if array is None else array.dtype)
            if array is not None:
                new[:old] = array
            return new

        g = lambda name, fill, shape=(): grown(getattr(self, name, None), fill, shape)  # noqa: E731
        self._hist_t = g("_hist_t", np.nan, (_HISTORY,))
        self._hist_p = g("_hist_p", np.nan, (_HISTORY, 3))
        self._hist_v = g("_hist_v", np.nan, (_HISTORY, 3))
        self._meas_t = g("_meas_t", np.nan, (_HISTORY,))  # raw detections: time [s]
        self._meas_z = g("_meas_z", np.nan, (_HISTORY,))  # height [m]
        self._born_t = g("_born_t", np.nan)
        self._parent = g("_parent", np.int64(-1))
        self._parent_gap = g("_parent_gap", np.nan)
        self._stopped_since = g("_stopped_since", np.nan)
        self._moved_t = g("_moved_t", -np.inf)
        # plan ties: the planned drone a track follows, and a candidate slot it keeps landing on
        self._tie = g("_tie", np.int64(-1))
        self._cand = g("_cand", np.int64(-1))
        self._cand_n = g("_cand_n", np.int64(0))
        self._cand_t = g("_cand_t", np.nan)  # first detection of the current candidate run [s]
        self._stray = g("_stray", False)  # seen off every slot while untied
        self._run_t = g("_run_t", np.nan, (_RUN,))  # detections off every slot since last on its own
        self._run_p = g("_run_p", np.nan, (_RUN, 3))
        self._run_n = g("_run_n", np.int64(0))
        self._count = {k: grown(getattr(self, "_count", {}).get(k), np.int64(0)) for k in FAULT_KINDS}
        self._raised = {k: grown(getattr(self, "_raised", {}).get(k), False) for k in FAULT_KINDS}
        self._free += list(range(capacity - 1, old - 1, -1))
        self._capacity = capacity

    def _rows(self, a: dict, t: float) -> np.ndarray:
        """State rows of this frame's tracks; new tracks get fresh rows (and a possible parent)."""
        ids = a["track_id"].tolist()
        new = [i for i, track_id in enumerate(ids) if track_id not in self._slot]
        if len(new) > len(self._free):
            self._grow(max(2 * self._capacity, self._capacity + len(new)))
        for i in new:
            row = self._free.pop()
            self._slot[ids[i]] = row
            self._reset(row)
            self._born_t[row] = t
        rows = np.fromiter((self._slot[i] for i in ids), np.int64, len(ids))
        if new and self._slots is None:
            self._find_parents(a, rows, np.asarray(new, np.int64), t)
        return rows

    def _reset(self, row: int) -> None:
        self._hist_t[row] = np.nan
        self._meas_t[row] = np.nan
        self._parent[row] = -1
        self._parent_gap[row] = np.nan
        self._stopped_since[row] = np.nan
        self._moved_t[row] = -np.inf
        self._tie[row] = self._cand[row] = -1
        self._cand_n[row] = self._run_n[row] = 0
        self._stray[row] = False
        for kind in FAULT_KINDS:
            self._count[kind][row] = 0
            self._raised[kind][row] = False

    def _gone(self, a: dict) -> np.ndarray:
        """Which of last frame's tracks are no longer reported (deleted)."""
        if self._prev is None:
            return np.zeros(0, bool)
        return ~np.isin(self._prev["track_id"], a["track_id"])

    def _release(self, gone: np.ndarray) -> None:
        if not gone.any():
            return
        for track_id, row in zip(self._prev["track_id"][gone].tolist(), self._prev["rows"][gone].tolist()):
            del self._slot[track_id]
            self._free.append(row)

    def _record(self, a, rows, t) -> None:
        """Appends this frame's filtered state and raw detection to each track's history."""
        column = self._frame % _HISTORY
        self._hist_t[rows, column] = t
        self._hist_p[rows, column] = a["position"]
        self._hist_v[rows, column] = a["velocity"]
        self._meas_t[rows, column] = np.where(np.isfinite(a["measurement_time"]), a["measurement_time"],
                                              np.where(a["misses"] == 0, t, np.nan))
        self._meas_z[rows, column] = a["measurement"][:, 2]

    def _raise(self, kind, a, rows, due, t, detail) -> list[FaultEvent]:
        due = due & ~self._raised[kind][rows]
        idx = np.flatnonzero(due)
        self._raised[kind][rows[idx]] = True
        pos = a["position"]
        return [FaultEvent(t, int(a["track_id"][i]), kind, float(pos[i, 0]), float(pos[i, 1]), float(pos[i, 2]),
                           detail(i)) for i in idx.tolist()]

    # ============================================================ without plan
    def _free_checks(self, a, rows, t) -> list[FaultEvent]:
        cfg = self.config
        hit = a["misses"] == 0
        settled = (t - self._born_t[rows] >= _SETTLE_S - 1e-9) & (a["hits"] >= cfg.settle_hits)
        watched = (a["state"] != "tentative") & (a["label"] != "bird") & settled
        fresh = watched & hit  # only a frame with a detection brings evidence
        events: list[FaultEvent] = []
        fall, sudden, sinking, fall_detail = self._fall(a, rows, t, fresh)
        drift, drift_detail = self._drift(a, rows, t)
        freeze, freeze_detail = self._freeze(a, rows, t)
        for kind, cond, detail in (("fall", fall, fall_detail), ("drift", drift, drift_detail),
                                   ("freeze", freeze, freeze_detail)):
            counter = self._count[kind]
            # a coasting track keeps its count (no new evidence either way)
            counter[rows] = np.where(fresh & cond, counter[rows] + 1, np.where(fresh, 0, counter[rows]))
            due = fresh & (counter[rows] >= cfg.sustain_frames)
            if kind == "fall":  # the onset fit already weighs a window of detections
                due |= fresh & sudden
            if kind in ("drift", "freeze"):  # a falling drone also leaves its formation: one cause, one event
                due &= ~self._raised["fall"][rows] & ~sinking
            if kind == "drift":
                due &= ~self._raised["freeze"][rows] & ~freeze
            events += self._raise(kind, a, rows, due, t, detail)
        if cfg.vanish_frames > 0:
            events += self._vanish(a, rows, t)
        events += self._split(a, rows, t)
        return events

    def _find_parents(self, a, rows, new, t) -> None:
        """A new track born next to a confirmed, currently seen track may be a part of it."""
        settled = t - self._born_t[rows] >= _SETTLE_S - 1e-9
        cand = np.flatnonzero((a["state"] == "confirmed") & (a["label"] != "bird") & settled)
        if len(cand) == 0:
            return
        tree = cKDTree(a["position"][cand])
        dist, idx = tree.query(a["position"][new], k=1, distance_upper_bound=self.config.split_radius_m)
        ok = np.isfinite(dist)
        self._parent[rows[new[ok]]] = a["track_id"][cand[idx[ok]]]
        self._parent_gap[rows[new[ok]]] = dist[ok]

    def _deleted(self, a: dict, gone: np.ndarray, t: float) -> list[FaultEvent]:
        """Tracks gone since the last frame: a confirmed one that was coasting has vanished."""
        if not gone.any():
            return []
        prev = self._prev
        rows = prev["rows"][gone]
        due = (prev["state"][gone] == "lost") & (prev["label"][gone] != "bird") & ~self._raised["vanish"][rows] \
            & (prev["hits"][gone] >= self.config.vanish_frames) \
            & self._unlikely_gap(prev["hits"][gone], prev["age"][gone], prev["misses"][gone] + 1)
        if self.config.vanish_shadow_m > 0 and due.any():
            where = np.flatnonzero(due)
            due[where] = ~self._shadowed(prev["position"][gone][where], prev["position"][~gone]
                                         if (~gone).any() else np.zeros((0, 3)))
        sub = {k: prev[k][gone] for k in ("track_id", "position")}
        return self._raise("vanish", sub, rows, due, t, lambda i: "track deleted while unseen")

    def _reference(self, rows, t: float, window: float):
        """Filtered position and velocity about ``window`` seconds ago (NaN if the track is younger)."""
        ht = self._hist_t[rows]
        target = t - window
        gap = np.abs(np.where(np.isnan(ht), np.inf, ht) - target)
        col = np.argmin(gap, axis=1)
        n = np.arange(len(rows))
        # a reference from the track's first second would carry the birth's unknown velocity
        ok = (gap[n, col] <= 0.25 * window) & (ht[n, col] - self._born_t[rows] >= _SETTLE_S)
        p = np.where(ok[:, None], self._hist_p[rows, col], np.nan)
        v = np.where(ok[:, None], self._hist_v[rows, col], np.nan)
        return p, v, np.where(ok, ht[n, col], np.nan)

    def _fall(self, a, rows, t, fresh):
        cfg = self.config
        vz = a["velocity"][:, 2]
        accel = np.full(len(rows), np.nan)
        zscore = np.full(len(rows), np.nan)
        sinking = vz < -cfg.fall_min_speed_mps
        cand = np.flatnonzero(fresh & sinking)  # the fit runs on these few only
        if len(cand):
            accel[cand], zscore[cand] = self._fit_onset(rows[cand], t)
        with np.errstate(invalid="ignore"):
            sudden = (accel >= cfg.fall_accel_mps2) & (zscore >= cfg.fall_sigma) & sinking
            cond = vz < -cfg.fall_speed_mps
        return cond, sudden, sinking, lambda i: (f"sinking at {-vz[i]:.1f} m/s" +
                                (f", accelerating down at {accel[i]:.1f} m/s²" if np.isfinite(accel[i]) else ""))

    def _fit_onset(self, rows, t):
        """Best downward acceleration (and its z-score) of an onset in the last fall_window_s.

        Per onset τ the raw detections' heights e(t_i) are fitted by least squares to
        b + c·(t_i - τ) - a·½·max(t_i - τ, 0)²; the onset with the largest z-score of ``a`` wins.
        Vectorised over the candidate tracks and their history.
        """
        cfg = self.config
        T = self._meas_t[rows]
        E = self._meas_z[rows]
        valid = np.isfinite(T) & np.isfinite(E) & (T >= t - cfg.fall_window_s - 1.0)
        with np.errstate(all="ignore"), _quiet():
            latest = np.nanmax(np.where(valid, T, np.nan), axis=1)  # the newest detection [s]
        T, E = np.where(valid, T, 0.0), np.where(valid, E, 0.0)
        w = valid.astype(np.float64)
        best_a = np.full(len(rows), np.nan)
        best_z = np.full(len(rows), -np.inf)
        step = 0.05
        for k in range(1, int(round(cfg.fall_window_s / step)) + 1):
            u = T - (latest - k * step)[:, None]  # onsets on a 50 ms grid before the newest detection
            h = -0.5 * np.maximum(u, 0.0) ** 2
            A = np.stack([np.ones_like(u), u, h], axis=-1) * w[..., None]  # [n, W, 3]
            N = np.einsum("nwi,nwj->nij", A, A)
            y = np.einsum("nwi,nw->ni", A, E * w)
            before = ((u < 0) & valid).sum(1)
            after = ((u > 0) & valid).sum(1)
            ok = (before >= 4) & (after >= 3)
            if not ok.any():
                continue
            N[~ok] = np.eye(3)
            sol = np.linalg.solve(N, y[..., None])[..., 0]
            resid = E - np.einsum("nwi,ni->nw", A, sol)  # zero at the invalid samples (A, E zeroed)
            dof = np.maximum(w.sum(1) - 3, 1)
            # a short window can fit its noise too well: never trust less than the known detection noise
            sigma = np.maximum(np.sqrt((resid**2).sum(1) / dof), cfg.noise_m)
            var = np.linalg.inv(N)[:, 2, 2] * sigma**2
            z = np.where(ok, sol[:, 2] / np.sqrt(var), -np.inf)
            better = z > best_z
            best_z = np.where(better, z, best_z)
            best_a = np.where(better, sol[:, 2], best_a)
        return best_a, np.where(np.isfinite(best_z), best_z, np.nan)

    def _drift(self, a, rows, t):
        """Moved drift_m further than its neighbours over drift_window_s, while those moved alike
        (a formation holding or moving as one; during a morph, where neighbours part ways,
        nothing can tell a drift from the choreography)."""
        cfg = self.config
        count = len(rows)
        cond = np.zeros(count, bool)
        off = np.full(count, np.nan)
        p_ref, _, _ = self._reference(rows, t, cfg.drift_window_s)
        disp = a["position"] - p_ref
        cand = np.flatnonzero(np.linalg.norm(np.nan_to_num(disp), axis=1) > cfg.drift_m)
        if len(cand):  # only candidates pay for the neighbour query
            near = self._neighbour_values(a, cand, disp)
            with np.errstate(all="ignore"), _quiet():
                med = np.nanmedian(near, axis=1)
                spread = np.nanmedian(np.linalg.norm(near - med[:, None, :], axis=2), axis=1)
            rel = np.linalg.norm(disp[cand] - med, axis=1)
            off[cand] = rel
            cond[cand] = (rel > cfg.drift_m) & (spread < 0.25 * cfg.drift_m)
        return cond, lambda i: f"{off[i]:.2f} m off its steady motion"

    def _freeze(self, a, rows, t):
        """Stopped for freeze_s while its neighbours move (a lone track: stopped after moving), by
        its displacement over the last second (the filter's velocity is too noisy to call "stopped")."""
        cfg = self.config
        count = len(rows)
        speed = np.linalg.norm(a["velocity"], axis=1)
        cond = np.zeros(count, bool)
        ref = np.full(count, np.nan)
        p_ref, _, t_ref = self._reference(rows, t, _SPEED_WINDOW_S)
        wspeed = np.linalg.norm(a["position"] - p_ref, axis=1) / np.maximum(t - t_ref, 1e-9)
        with np.errstate(invalid="ignore"):
            stopped = wspeed <= cfg.freeze_stop_mps
            self._moved_t[rows[wspeed >= cfg.freeze_move_mps]] = t
        since = self._stopped_since[rows]
        self._stopped_since[rows] = np.where(stopped, np.where(np.isnan(since), t, since), np.nan)
        cand = np.flatnonzero((t - self._stopped_since[rows]) >= cfg.freeze_s)
        if len(cand):
            with np.errstate(all="ignore"), _quiet():
                med = np.nanmedian(self._neighbour_values(a, cand, wspeed[:, None])[:, :, 0], axis=1)
            moving = med >= cfg.freeze_move_mps
            lone = np.isnan(med) & (t - self._moved_t[rows[cand]] <= cfg.freeze_s + _SPEED_WINDOW_S + 0.5)
            ref[cand] = med
            speed[cand] = wspeed[cand]
            cond[cand] = moving | lone
        return cond, lambda i: (f"speed {speed[i]:.2f} m/s while its neighbours move at {ref[i]:.2f} m/s"
                                if np.isfinite(ref[i]) else f"stopped for {cfg.freeze_s:.1f} s after moving")

    def _neighbour_values(self, a, idx, values) -> np.ndarray:
        """``values`` of the other drone tracks within neighbour_radius_m of each ``idx``,
        shape [len(idx), k, d], NaN where there is no neighbour."""
        pool = np.flatnonzero((a["state"] != "tentative") & (a["label"] != "bird"))
        k = min(_NEIGHBOURS + 1, len(pool))
        if k < 2:
            return np.full((len(idx), 1, values.shape[1]), np.nan)
        dist, nb = cKDTree(a["position"][pool]).query(a["position"][idx], k=k,
                                                       distance_upper_bound=self.config.neighbour_radius_m)
        dist, nb = dist.reshape(len(idx), k), nb.reshape(len(idx), k)
        ok = np.isfinite(dist)
        other = np.where(ok, pool[np.minimum(nb, len(pool) - 1)], -1)
        ok &= other != idx[:, None]
        return np.where(ok[:, :, None], values[np.maximum(other, 0)], np.nan)

    def _vanish(self, a, rows, t) -> list[FaultEvent]:
        cfg = self.config
        # a track seen at least as often as it is now missed was no flicker
        cand = np.flatnonzero((a["state"] == "lost") & (a["misses"] >= cfg.vanish_frames) & (a["label"] != "bird")
                              & (a["hits"] >= cfg.vanish_frames) & ~self._raised["vanish"][rows]
                              & self._unlikely_gap(a["hits"], a["age"], a["misses"]))
        if len(cand) == 0:
            return []
        if cfg.vanish_miss_probability > 0:  # sparse returns: a neighbour is "seen" while its gap is ordinary
            seen = (~self._unlikely_gap(a["hits"], a["age"], a["misses"])).astype(np.float64)[:, None]
        else:
            seen = (a["misses"] == 0).astype(np.float64)[:, None]
        with np.errstate(all="ignore"), _quiet():  # median of 0/1: most neighbours seen?
            share = np.nanmedian(self._neighbour_values(a, cand, seen), axis=1)[:, 0]
        due = np.zeros(len(rows), bool)
        due[cand] = np.isnan(share) | (share >= 0.5)
        if cfg.vanish_shadow_m > 0 and due.any():
            where = np.flatnonzero(due)
            due[where] = ~self._shadowed(a["position"][where], a["position"])
        return self._raise("vanish", a, rows, due, t, lambda i: f"unseen for {a['misses'][i]} frames")

    def _shadowed(self, lost: np.ndarray, others: np.ndarray) -> np.ndarray:
        """Whether another track sits in front of each lost one on its line of sight.

        The sensor is at the origin (DESIGN.md); a track nearer to it by more than
        ``vanish_shadow_m`` and within ``vanish_shadow_m`` of the ray to a lost track hides that
        track (a drone behind a drone returns nothing): its silence is no vanish.
        """
        r = self.config.vanish_shadow_m
        if len(lost) == 0 or len(others) == 0:
            return np.zeros(len(lost), bool)
        rng = np.linalg.norm(lost, axis=1)
        u = lost / np.maximum(rng, 1e-9)[:, None]
        along = others @ u.T  # [others, lost]
        perp2 = np.einsum("od,od->o", others, others)[:, None] - along**2
        front = (along > 0) & (along < rng[None, :] - r) & (perp2 < r * r)
        return front.any(axis=0)

    def _unlikely_gap(self, hits, age, misses) -> np.ndarray:
        """Whether a run of ``misses`` frames is improbable for a track seen ``hits`` of ``age`` frames.

        With sparse returns (a far drone hit every few frames) long gaps are normal: the run only
        counts when (1 - rate)^misses < ``vanish_miss_probability`` (0: every run counts), rate
        being the track's hit rate before this gap, hits / (age - misses).
        """
        p = self.config.vanish_miss_probability
        if p <= 0:
            return np.ones(len(hits), bool)
        seen_span = np.asarray(age, np.float64) - np.asarray(misses, np.float64)  # before this gap
        rate = np.clip(np.asarray(hits, np.float64) / np.maximum(seen_span, 1.0), 1e-6, 1.0)
        return np.asarray(misses, np.float64) * np.log1p(-np.minimum(rate, 1 - 1e-12)) < np.log(p)

    def _split(self, a, rows, t) -> list[FaultEvent]:
        cfg = self.config
        parent = self._parent[rows]
        young = (parent >= 0) & (t - self._born_t[rows] <= cfg.split_window_s) & (a["hits"] >= 2) \
            & (a["label"] != "bird") & ~self._raised["split"][rows]
        cand = np.flatnonzero(young)
        if len(cand) == 0:
            return []
        present = np.flatnonzero(np.isin(a["track_id"], parent[cand]))
        index_of = dict(zip(a["track_id"][present].tolist(), present.tolist()))
        due = np.zeros(len(rows), bool)
        sep = np.full(len(rows), np.nan)
        for i in cand.tolist():  # only young tracks next to a parent: a handful per frame
            j = index_of.get(int(parent[i]))
            if j is None:
                continue
            sep[i] = float(np.linalg.norm(a["position"][i] - a["position"][j]))
            # a part moves away from where it was born; a neighbour or a duplicate does not
            due[i] = (sep[i] >= cfg.split_min_separation_m) & (sep[i] - self._parent_gap[rows[i]] >= _SPLIT_GROWTH_M)
        return self._raise("split", a, rows, due, t,
                           lambda i: f"part of track {parent[i]}, {sep[i]:.2f} m away after {t - self._born_t[rows[i]]:.2f} s")


class _PlanSlots:
    """Fault tests against a show plan: detections read against the planned slots.

    Per planned drone it keeps when it was last seen on its slot (by any track), how often, the
    last track that followed it and whether a fault was reported for it (one per drone).
    """

    def __init__(self, owner: FaultDetector):
        self.owner = owner
        self.cfg = owner.config
        self.plan = owner.plan
        self.count = 0
        self.dt = 0.1  # frame period [s], measured from the frame times
        self._last_t = None
        self.history: deque = deque(maxlen=80)  # (t, positions, velocities) of past frames
        self.orphans: deque = deque()  # detections off every slot: [t, position, track id, explained, bird]
        # drones reported faulty: [last sighting [s], position, slot, fall onset (NaN: none), drift velocity]
        self.faulty: list = []
        self.sightings: deque = deque()  # per frame: (t, directions [n, 3], ranges [n], slot seen or -1)

    @property
    def gate(self) -> float:
        return self.cfg.plan_gate_sigma * self.cfg.noise_m

    def _size(self, count: int) -> None:
        self.count = count
        self.last_on = np.full(count, -np.inf)  # last detection on the slot [s]
        self.last_pos = np.full((count, 3), np.nan)  # … and where
        self.first_on = np.full(count, np.nan)
        self.on_frames = np.zeros(count, np.int64)  # frames with a detection on the slot
        self.silent = np.zeros(count, np.int64)  # frames since the last one
        self.track = np.full(count, -1, np.int64)  # last track tied to it
        self.done = np.zeros(count, bool)  # a fault was reported for this drone

    # --------------------------------------------------------------- per frame
    def update(self, a, rows, t) -> list[FaultEvent]:
        P, V = self._plan_state(t)
        if self._last_t is not None and t > self._last_t:
            self.dt = 0.9 * self.dt + 0.1 * min(t - self._last_t, 1.0) if self.owner._frame > 2 else t - self._last_t
        self._last_t = t
        self.history.append((t, P.astype(np.float32), V.astype(np.float32)))  # float32: 15,000 drones
        while self.orphans and self.orphans[0][0] < t - self.cfg.evidence_window_s:
            self.orphans.popleft()
        tree = cKDTree(P)
        idx = np.flatnonzero((a["misses"] == 0) & np.isfinite(a["measurement"][:, 0]))
        events: list[FaultEvent] = []
        self.silent += 1
        while self.sightings and self.sightings[0][0] < t - _SIGHTINGS_S:
            self.sightings.popleft()
        if len(idx):
            events += self._detections(a, rows, t, idx, P, V, tree)
        if self.cfg.vanish_frames > 0:
            events += self._vanish(a, rows, t, P)
        return events

    def _plan_state(self, t: float):
        h = 0.05
        pos = np.asarray(self.plan.positions(t), np.float64)
        vel = (np.asarray(self.plan.positions(t + h)) - np.asarray(self.plan.positions(t - h))) / (2 * h)
        if len(pos) != self.count:
            self._size(len(pos))
        return pos, vel

    def _planned(self, slot: int, times: np.ndarray):
        """Planned position and velocity of ``slot`` at ``times`` [s] (from the kept frames,
        moved on at their velocity; older or newer times from the nearest kept frame)."""
        ht = np.fromiter((h[0] for h in self.history), np.float64, len(self.history))
        k = np.clip(np.searchsorted(ht, times, side="right") - 1, 0, len(ht) - 1)
        p0 = np.stack([self.history[j][1][slot] for j in k]).astype(np.float64)
        v0 = np.stack([self.history[j][2][slot] for j in k]).astype(np.float64)
        return p0 + v0 * (np.asarray(times) - ht[k])[:, None], v0

    def _slot_at(self, slot: int, t: float) -> np.ndarray:
        """Planned position of ``slot`` at any time [s] (kept frames when they cover it)."""
        if self.history and self.history[0][0] <= t <= self.history[-1][0] + 0.5:
            return self._planned(slot, np.array([t]))[0][0]
        return np.asarray(self.plan.positions(t), np.float64)[slot]

    def _detections(self, a, rows, t, idx, P, V, tree) -> list[FaultEvent]:
        """This frame's detections (rows ``idx`` of ``a``): the slots they show, the ties they make,
        and the faults the ones off every slot reveal."""
        d = self._sort(a, rows, t, idx, P, V, tree)
        self._note_slots(t, d)
        self._update_ties(a, idx, d)
        return self._off_plan(a, rows, t, idx, P, d)

    def _sort(self, a, rows, t, idx, P, V, tree) -> dict:
        """Sorts detections into on their own slot / near another slot / off every slot."""
        cfg = self.cfg
        m = a["measurement"][idx].astype(np.float64)
        mt = a["measurement_time"][idx]
        mt = np.where(np.isfinite(mt), mt, t)
        k = min(4, self.count)
        near = tree.query(m, k=k)[1].reshape(len(idx), k)
        # exact distances at the detection time (the plan moves up to a few m/s within a frame)
        dist = np.linalg.norm(P[near] + V[near] * (mt - t)[:, None, None] - m[:, None, :], axis=2)
        r = rows[idx]
        tie = self.owner._tie[r]
        tied = tie >= 0
        slot = np.maximum(tie, 0)
        own = np.where(tied, np.linalg.norm(P[slot] + V[slot] * (mt - t)[:, None] - m, axis=1), np.inf)
        other = np.where(near == tie[:, None], np.inf, dist)
        best = np.argmin(other, axis=1)
        n_other, d_other = near[np.arange(len(idx)), best], other[np.arange(len(idx)), best]
        on_own = own <= self.gate
        # a tied track landing near another slot: an identity question, no evidence (drift_reclaim_m
        # 0: it is evidence); an untied one landing on a slot: a tie candidate
        near_other = ~on_own & np.where(tied, d_other <= cfg.drift_reclaim_m, d_other <= self.gate)
        clear = ~on_own & ~near_other & np.where(tied, True, d_other > max(self.gate, cfg.drift_reclaim_m))
        seen_slot = np.where(on_own, tie, np.where(d_other <= self.gate, n_other, -1))
        return {"m": m, "mt": mt, "r": r, "tie": tie, "on_own": on_own, "near_other": near_other, "clear": clear,
                "n_other": n_other, "seen_slot": seen_slot}

    def _note_slots(self, t, d) -> None:
        """Slots seen this frame (by any track), and every detection's direction for `_in_sight`."""
        m, seen_slot = d["m"], d["seen_slot"]
        rng = np.linalg.norm(m, axis=1)
        self.sightings.append((t, m / np.maximum(rng, 1e-9)[:, None], rng, seen_slot))
        seen = seen_slot >= 0
        if not seen.any():
            return
        s = seen_slot[seen]
        self.first_on[s[np.isnan(self.first_on[s])]] = t
        self.last_on[s] = np.maximum(self.last_on[s], d["mt"][seen])
        self.last_pos[s] = m[seen]
        us = np.unique(s)
        self.on_frames[us] += 1
        self.silent[us] = 0

    def _update_ties(self, a, idx, d) -> None:
        """On its own slot a track's run restarts; landing on one other slot again and again
        (for plan_tie_s) ties it there; seen off every slot while untied, it never ties."""
        cfg, o = self.cfg, self.owner
        r, tie, n_other, mt = d["r"], d["tie"], d["n_other"], d["mt"]
        o._run_n[r[d["on_own"]]] = 0
        o._cand_n[r[d["on_own"]]] = 0
        hop = np.flatnonzero(d["near_other"])
        if len(hop):
            rh = r[hop]
            same = (o._cand[rh] == n_other[hop]) & (o._cand_n[rh] > 0)
            o._cand_n[rh] = np.where(same, o._cand_n[rh] + 1, 1)
            o._cand_t[rh] = np.where(same, o._cand_t[rh], mt[hop])
            o._cand[rh] = n_other[hop]
            # a drone passing another's slot stays on it only briefly
            ready = (o._cand_n[rh] >= cfg.plan_tie_hits) & (mt[hop] - o._cand_t[rh] >= cfg.plan_tie_s - 1e-6)
            now = hop[ready & ~o._stray[rh]]
            o._tie[r[now]] = n_other[now]
            o._run_n[r[now]] = 0
            o._cand_n[r[now]] = 0
            self.track[n_other[now]] = a["track_id"][idx[now]]
        o._cand_n[r[d["clear"]]] = 0
        # a track seen off every slot before it was tied follows no planned drone (a bird, a part,
        # a faulty drone): it cannot pass for a drone leaving its slot
        o._stray[r[d["clear"] & (tie < 0)]] = True
        live = np.flatnonzero(d["on_own"])
        self.track[tie[live]] = a["track_id"][idx[live]]

    def _off_plan(self, a, rows, t, idx, P, d) -> list[FaultEvent]:
        """Detections off every slot: buffered (unless a drone reported faulty explains them),
        added to their tied track's run, and tried as faults."""
        o = self.owner
        off = np.flatnonzero(d["clear"])
        if len(off) == 0:
            return []
        m, mt, r, tie = d["m"], d["mt"], d["r"], d["tie"]
        explained = np.zeros(len(off), bool)
        for n, i in enumerate(off.tolist()):
            explained[n] = any(o._raised[k][r[i]] for k in FAULT_KINDS) or self._of_faulty(float(mt[i]), m[i])
            self.orphans.append([float(mt[i]), m[i].copy(), int(a["track_id"][idx[i]]), bool(explained[n]),
                                 a["label"][idx[i]] == "bird"])
        events: list[FaultEvent] = []
        tied = off[(tie[off] >= 0) & ~explained]
        if len(tied):
            col = o._run_n[r[tied]] % _RUN
            o._run_t[r[tied], col] = mt[tied]
            o._run_p[r[tied], col] = m[tied]
            o._run_n[r[tied]] += 1
            for i in tied.tolist():
                events += self._tied_checks(a, idx[i], r[i], int(tie[i]), t)
        return events + self._orphan_checks(a, t, P, m[off], mt[off], idx[off])

    def _of_faulty(self, t: float, q: np.ndarray) -> bool:
        """Whether a detection off every slot can be a drone already reported faulty, and follows
        it if so. Since its last sighting a frozen drone stayed put, a drifting one kept drifting
        off its slot at the fitted velocity (a drone that lost a rotor is carried along with its
        slot), each within the gate plus 1 m/s of it; a fallen one also fell (at most at g) and is
        let go twice the evidence window after its last sighting."""
        cfg = self.cfg
        window = cfg.evidence_window_s
        self.faulty = [f for f in self.faulty if not (np.isfinite(f[3]) and t - f[0] > 2.0 * window)]
        for f in self.faulty:
            tf, pf, slot, onset, drift = f
            dt = max(t - tf, 0.0)
            if np.isfinite(onset):  # fallen at onset: at most a free fall deeper since
                reach = self.gate + cfg.drift_max_speed_mps * min(dt, 1.0)
                down = pf[2] - q[2]
                deeper = 0.5 * G * ((t - onset) ** 2 - (tf - onset) ** 2)
                ok = np.linalg.norm((q - pf)[:2]) <= reach and -self.gate <= down <= deeper + reach
            else:  # stayed put (frozen), or carried along with its slot while drifting off it
                reach = self.gate + 1.0 * min(dt, window)
                moved = self._slot_at(slot, t) - self._slot_at(slot, tf)
                ok = min(np.linalg.norm(q - pf), np.linalg.norm(q - pf - moved - drift * dt)) <= reach
            if ok:
                f[0], f[1] = t, q.copy()
                return True
        return False

    # -------------------------------------------------------- one tied track
    def _run(self, row: int, t: float):
        """The track's detections off every slot since it was last on its own (within the
        evidence window), by time."""
        o = self.owner
        n = int(min(o._run_n[row], _RUN))
        T, Q = o._run_t[row], o._run_p[row]
        order = np.argsort(np.where(np.isfinite(T), T, np.inf))[:n]
        keep = order[T[order] >= t - self.cfg.evidence_window_s]
        return T[keep], Q[keep]

    def _tied_checks(self, a, i, row, slot, t) -> list[FaultEvent]:
        """A tied track's run of detections off its slot, fitted to a fall, a freeze, a drift."""
        cfg, o = self.cfg, self.owner
        if self.done[slot] or any(o._raised[k][row] for k in FAULT_KINDS):
            return []
        T, Q = self._run(row, t)
        if len(T) == 0 or self.last_on[slot] > T[0] + 1e-6:  # its drone was seen on the slot since
            return []
        for fit in (self._fall_fit, self._freeze_fit, self._drift_fit):  # fewest free parameters first
            found = fit(slot, T, Q)
            if found is not None:
                return self._report(found[0], a, i, slot, t, f"{found[1]} (plan drone {slot})", onset=found[2],
                                    drift=found[4] if len(found) > 4 else None)
        off = np.linalg.norm(Q - self._planned(slot, T)[0], axis=1)
        k = cfg.sustain_frames
        if len(T) >= k and (off[-k:] >= cfg.drift_m).all():
            return self._report("drift", a, i, slot, t, f"{off[-1]:.2f} m off its slot (plan drone {slot})")
        return []

    def _onsets(self, slot: int, first: float) -> np.ndarray:
        """Onsets to try: from a second before the slot's last sighting (a fault shows only once
        the drone is a gate off its slot) to the first off-plan detection."""
        lo = max(self.last_on[slot] - 1.0, first - self.cfg.evidence_window_s)
        return np.arange(first, lo - 1e-9, -_ONSET_STEP_S)[::-1]

    def _evidence(self, slot, T, Q):
        """The slot's last sighting on it (when before T) joined to the detections off it: a fit
        must agree with both. Returns times [n], positions [n, 3], planned positions [n, 3] and
        how many leading rows are that sighting (0 or 1)."""
        tl = self.last_on[slot]
        if np.isfinite(tl) and tl < T[0] and np.isfinite(self.last_pos[slot]).all():
            T, Q, pre = np.r_[tl, T], np.vstack([self.last_pos[slot], Q]), 1
        else:
            pre = 0
        return T, Q, self._planned(slot, T)[0], pre

    def _fall_fit(self, slot, T, Q, *, subset: bool = False):
        """Detections (T [n] [s], Q [n, 3] [m]) off the slot where its planned state at one onset τ,
        falling at g, puts them; ``subset``: the newest and enough others (detections of unrelated
        objects mixed in), else all. Returns (kind, detail, onset, used [n] bool) or None."""
        cfg = self.cfg
        taus = self._onsets(slot, T[0])
        if len(T) < cfg.fall_detections or len(taus) == 0:
            return None
        T, Q, plan_T, pre = self._evidence(slot, T, Q)
        p_tau, v_tau = self._planned(slot, taus)  # [k, 3]
        dt = T[None, :] - taus[:, None]  # [k, n]
        after = dt > 0
        fallen = p_tau[:, None, :] + v_tau[:, None, :] * dt[..., None]
        fallen[..., 2] -= 0.5 * G * dt**2
        pred = np.where(after[..., None], fallen, plan_T[None])
        dz = np.abs(Q[None, :, 2] - pred[..., 2])
        dxy = np.linalg.norm(Q[None, :, :2] - pred[..., :2], axis=2)
        # height: free fall is exact for the second or two a fall is in view; across: the drone's
        # own velocity is known only roughly
        fit = (dz <= 0.5 * self.gate) & (dxy <= self.gate + cfg.fall_tolerance_mps * np.maximum(dt, 0.0))
        ev = fit[:, pre:]
        if subset:
            span = np.array([np.ptp(T[pre:][f]) if f.any() else 0.0 for f in ev])
            ok = (ev.sum(1) >= cfg.fall_detections) & ev[:, -1] & (span >= 0.05) & fit[:, :pre].all(1)
        else:
            ok = fit.all(1)
        drop = plan_T[-1, 2] - Q[-1, 2]
        # the fitted detections must show a descent (from the last sighting on the slot, or among
        # themselves) that noise on a hovering or slowly sinking object cannot fake
        sunk = np.where(fit, (plan_T[:, 2] - Q[:, 2])[None], np.nan)
        if pre:  # the last sighting anchors the descent only when it came after the onset
            sunk[:, 0] = np.where(fit[:, 0] & after[:, 0], 0.0, np.nan)
        with np.errstate(all="ignore"), _quiet():
            descent = np.nanmax(sunk, axis=1) - np.nanmin(sunk, axis=1)
        ok &= (0.5 * G * dt[:, -1] ** 2 >= self.gate) & (drop >= self.gate) & (np.nan_to_num(descent) >= self.gate)
        if not ok.any():
            return None
        j = np.flatnonzero(ok)[np.argmax(ev[ok].sum(1))]
        return ("fall", f"fell {drop:.1f} m below its slot in {dt[j, -1]:.2f} s ({int(ev[j].sum())} detections fit g)",
                float(taus[j]), ev[j])

    def _freeze_fit(self, slot, T, Q):
        """All detections where the slot was at one onset τ, while the slot moved freeze_lag_m on."""
        cfg = self.cfg
        taus = self._onsets(slot, T[0])
        if len(T) < cfg.freeze_detections or len(taus) == 0:
            return None
        T, Q, plan_T, pre = self._evidence(slot, T, Q)
        p_tau, _ = self._planned(slot, taus)
        after = T[None, :] > taus[:, None]
        pred = np.where(after[..., None], p_tau[:, None, :], plan_T[None])
        err = np.linalg.norm(Q[None] - pred, axis=2)
        lag = np.linalg.norm(plan_T[-1][None] - p_tau, axis=1)
        ok = (err <= self.gate).all(1) & (lag >= max(cfg.freeze_lag_m, self.gate))
        if not ok.any():
            return None
        j = np.flatnonzero(ok)[np.argmax(lag[ok])]
        return ("freeze", f"holds still {lag[j]:.2f} m behind its moving slot for {T[-1] - taus[j]:.2f} s",
                float(taus[j]), None)

    def _drift_fit(self, slot, T, Q, *, subset: bool = False):
        """All detections on a steady drift u·(t - τ) off the slot, |u| <= drift_max_speed_mps;
        ``subset``: the newest and enough others (the worst fitting dropped one by one)."""
        cfg = self.cfg
        keep = np.ones(len(T), bool)
        while keep.sum() >= cfg.drift_detections:
            Tk, Qk = T[keep], Q[keep]
            taus = self._onsets(slot, Tk[0])
            if len(taus) == 0 or np.ptp(Tk) < 0.3:
                return None
            Te, Qe, plan_T, pre = self._evidence(slot, Tk, Qk)
            resid = Qe - plan_T
            x = np.maximum(Te[None, :] - taus[:, None], 0.0)  # [k, n]
            u = np.einsum("kn,nd->kd", x, resid) / np.maximum((x**2).sum(1), 1e-9)[:, None]  # least squares
            err = np.linalg.norm(resid[None] - x[..., None] * u[:, None, :], axis=2)
            speed = np.linalg.norm(u, axis=1)
            ok = (err <= self.gate).all(1) & (speed <= cfg.drift_max_speed_mps)
            if ok.any():
                j = np.flatnonzero(ok)[np.argmin(err[ok].max(1))]
                used = keep.copy()
                return ("drift", f"{np.linalg.norm(resid[-1]):.2f} m off its slot, drifting at {speed[j]:.2f} m/s",
                        float(taus[j]), used, u[j])
            if not subset:
                return None
            j = np.argmin(err.max(1))
            worst = np.argmax(err[j, pre:-1]) if len(Tk) > 1 else -1  # never the newest
            if worst < 0:
                return None
            keep[np.flatnonzero(keep)[worst]] = False
        return None

    def _part_fit(self, slot, T, Q):
        """The newest detection and others where a part that came off the slot at one onset τ
        would be: sunk between a drag-limited fall (terminal 2 m/s) and a free fall. Returns
        (count, drop [m], first detection of the part [s], used [n] bool) or None."""
        cfg = self.cfg
        taus = np.arange(T[-1], T[-1] - cfg.evidence_window_s - 1e-9, -_ONSET_STEP_S)[::-1]
        plan_T, _ = self._planned(slot, T)
        drop = plan_T[:, 2] - Q[:, 2]
        horiz = np.linalg.norm(Q[:, :2] - plan_T[:, :2], axis=1)
        dt = np.maximum(T[None, :] - taus[:, None], 0.0)
        v_lo, tau_lo = 2.0, 2.0 / G
        lo = v_lo * (dt - tau_lo * (1.0 - np.exp(-dt / tau_lo)))
        fit = (drop[None] >= lo - self.gate) & (drop[None] <= np.minimum(0.5 * G * dt**2 + self.gate, cfg.split_drop_m)) \
            & (horiz[None] <= cfg.split_radius_m + self.gate + cfg.fall_tolerance_mps * dt) & (T[None] > taus[:, None])
        counted = fit.sum(1) * fit[:, -1]
        span = np.array([np.ptp(T[f]) if f.any() else 0.0 for f in fit])
        gaps = np.array([np.diff(T[f]).max(initial=0.0) for f in fit])  # a part falls out of sight fast
        ok = (counted >= cfg.split_detections) & (span >= 0.05) & (gaps <= 1.0)
        if not ok.any():
            return None
        j = np.flatnonzero(ok)[np.argmax(counted[ok])]
        sel = fit[j]
        # a part sinks, between every two sightings, and drifts across no faster than a drone flies;
        # a bird or a neighbour below does neither
        dT = np.diff(T[sel])
        sinks = -np.diff(Q[sel, 2]) >= v_lo * 0.5 * dT - 2.0 * cfg.noise_m
        across = np.linalg.norm(np.diff(Q[sel, :2], axis=0), axis=1) <= cfg.drift_max_speed_mps * dT + self.gate
        if drop[-1] < cfg.split_min_separation_m or drop[-1] - drop[sel][0] < 2.0 * cfg.noise_m \
                or not (sinks.all() and across.all()):
            return None
        return int(sel.sum()), float(drop[-1]), float(T[sel].min()), sel

    # ------------------------------------------------------------- orphans
    def _orphan_checks(self, a, t, P, m, mt, idx) -> list[FaultEvent]:
        """Each new detection off every slot (with the buffered ones) tried as the fall of a slot
        above it silent since, else a part falling off a drone still seen, else a steady drift of
        a slot silent since: the candidate explaining most detections is reported."""
        if len(self.orphans) < 2:
            return []
        buf = {"t": np.array([o[0] for o in self.orphans]), "p": np.stack([o[1] for o in self.orphans]),
               "id": np.array([o[2] for o in self.orphans]), "used": np.array([o[3] for o in self.orphans]),
               "bird": np.array([o[4] for o in self.orphans])}
        buf["static"] = self._static(buf["t"], buf["p"])
        tree2 = cKDTree(P[:, :2])
        events: list[FaultEvent] = []
        for q, tq, i in zip(m, mt, idx.tolist()):
            newest = np.flatnonzero((buf["t"] == tq) & (buf["id"] == a["track_id"][i]))
            if len(newest) == 0 or buf["used"][newest[-1]] or buf["static"][newest[-1]]:
                continue
            falls, parts = self._falling_candidates(newest[-1], buf, P, tree2)
            free = ~buf["used"] & ~buf["static"]
            drifts = [] if falls or parts else self._orphan_drifts(buf["t"], buf["p"], free, newest[-1], P)
            events += self._orphan_report(a, t, i, q, buf["used"], falls, parts, drifts)
        return events

    def _falling_candidates(self, k, buf, P, tree2):
        """Slots above detection ``k`` whose drone may have fallen ([(count, slot, fit, selection)])
        or lost a part that falls (same form)."""
        cfg = self.cfg
        q = buf["p"][k]
        reach = 1.0 + cfg.split_radius_m + cfg.fall_tolerance_mps * cfg.evidence_window_s
        falls, parts = [], []
        for slot in tree2.query_ball_point(q[:2], reach):
            if P[slot, 2] < q[2] + 0.5 * self.gate:
                continue
            sel = self._below(slot, buf["t"], buf["p"], ~buf["used"] & ~buf["static"], k)
            if sel is None:
                continue
            after = sel[buf["t"][sel] > self.last_on[slot] - 1e-6]  # a falling drone is not seen on its slot since
            if len(after) >= cfg.fall_detections and after[-1] == k:
                found = self._fall_fit(slot, buf["t"][after], buf["p"][after], subset=True)
                if found is not None:
                    falls.append((int(found[3].sum()), slot, found, after))
                    continue
            sel = sel[~buf["bird"][sel]]  # birds below a show are what a falling part is told from
            if not falls and len(sel) >= 2 and sel[-1] == k:
                part = self._part_fit(slot, buf["t"][sel], buf["p"][sel])
                if part is not None and self.last_on[slot] > part[2] + 1e-6:  # the drone seen after its part
                    parts.append((part[0], slot, part, sel))
        return falls, parts

    def _orphan_report(self, a, t, i, q, used, falls, parts, drifts) -> list[FaultEvent]:
        """The event of the best candidate (a fall before a part before a drift); its detections
        are explained from now on."""
        if falls:
            _, slot, found, sel = max(falls, key=lambda f: f[0])
            self._mark(sel[found[3]], used)
            if self.done[slot]:
                return []
            return self._report("fall", a, self._track_index(a, self.track[slot]), slot, t,
                                f"{found[1]} (plan drone {slot}, its detections in other tracks)", where=q, onset=found[2])
        if parts:
            _, slot, part, sel = max(parts, key=lambda f: f[0])
            self._mark(sel[part[3]], used)
            if self.done[slot]:
                return []
            return self._report("split", a, i, slot, t, f"part of plan drone {slot} (track {self.track[slot]}), "
                                f"{part[1]:.1f} m below it and falling ({part[0]} detections)")
        if drifts:
            # the most detections explained, at the slowest drift: the likeliest drone
            _, slot, found, sel = max(drifts, key=lambda f: (f[0], -np.linalg.norm(f[2][4])))
            self._mark(sel[found[3]], used)
            return self._report("drift", a, self._track_index(a, self.track[slot]), slot, t,
                                f"{found[1]} (plan drone {slot}, its detections in other tracks)", where=q, drift=found[4])
        return []

    def _orphan_drifts(self, OT, OP, free, k, P) -> list:
        """Slots silent since before detection ``k`` from which a steady drift reaches it and
        enough other unexplained detections: [(count, slot, fit, selection)]."""
        cfg = self.cfg
        tq, q = OT[k], OP[k]
        vmax, window = cfg.drift_max_speed_mps, cfg.evidence_window_s
        out = []
        for slot in cKDTree(P).query_ball_point(q, self.gate + vmax * window):
            since = self.last_on[slot]
            if self.done[slot] or not np.isfinite(since) or tq - since < 0.3:
                continue
            plan_O, _ = self._planned(slot, OT)
            reach = self.gate + vmax * np.minimum(OT - since, window)
            sel = np.flatnonzero(free & (OT > since) & (OT <= tq) & (np.linalg.norm(OP - plan_O, axis=1) <= reach))
            if k not in sel or len(sel) < cfg.drift_detections:
                continue
            sel = np.r_[sel[sel != k][np.argsort(OT[sel[sel != k]], kind="stable")], k]
            found = self._drift_fit(slot, OT[sel], OP[sel], subset=True)
            if found is not None:
                out.append((int(found[3].sum()), slot, found, sel))
        return out

    def _static(self, OT, OP) -> np.ndarray:
        """Buffered detections with another one near them (within the gate) at least 0.3 s apart:
        something that stays put (clutter, a hovering object) — no falling drone or part."""
        if len(OT) < 2:
            return np.zeros(len(OT), bool)
        pairs = cKDTree(OP).query_pairs(self.gate, output_type="ndarray")
        out = np.zeros(len(OT), bool)
        if len(pairs):
            far = np.abs(OT[pairs[:, 0]] - OT[pairs[:, 1]]) >= 0.3
            out[pairs[far].ravel()] = True
        return out

    def _below(self, slot, OT, OP, free, newest):
        """Unexplained detections under ``slot`` (by time, ``newest`` last), or None if too few."""
        cfg = self.cfg
        plan_O, _ = self._planned(slot, OT)
        horiz = np.linalg.norm(OP[:, :2] - plan_O[:, :2], axis=1)
        tq = OT[newest]
        sel = np.flatnonzero(free & (plan_O[:, 2] - OP[:, 2] >= 0.5 * self.gate) & (OT <= tq)
                             & (horiz <= 1.0 + cfg.split_radius_m + cfg.fall_tolerance_mps * (tq - OT)))
        sel = np.r_[sel[sel != newest][np.argsort(OT[sel[sel != newest]], kind="stable")], newest]
        return sel if len(sel) >= 2 else None

    def _mark(self, used_idx, used) -> None:
        """Marks buffered detections as explained (a part of one fault is no evidence of another)."""
        for j in np.asarray(used_idx).tolist():
            used[j] = True
            self.orphans[j][3] = True

    @staticmethod
    def _track_index(a, track_id: int) -> int:
        hit = np.flatnonzero(a["track_id"] == track_id)
        return int(hit[0]) if len(hit) else -1

    def _report(self, kind, a, i, slot, t, detail, *, part=-1, where=None, onset=np.nan,
                drift=None) -> list[FaultEvent]:
        """One event for planned drone ``slot`` (reported once); the drone is followed from now on
        (`_of_faulty`) so that its later detections raise nothing more."""
        self.done[slot] = True
        o = self.owner
        seen = where if where is not None else (a["measurement"][i] if i >= 0 else None)
        if kind != "vanish" and seen is not None and np.isfinite(seen).all():
            t_seen = float(np.nan_to_num(a["measurement_time"][i], nan=t)) if where is None else t
            self.faulty.append([t_seen, np.asarray(seen, np.float64).copy(), slot, onset if kind == "fall" else np.nan,
                                np.zeros(3) if drift is None or kind == "freeze" else np.asarray(drift, np.float64)])
        if i >= 0:
            track_id = int(a["track_id"][i])
            o._raised[kind][o._slot[track_id]] = True
            for orphan in self.orphans:  # its detections off the plan so far are this fault's
                if orphan[2] == track_id:
                    orphan[3] = True
        else:
            track_id = int(self.track[slot]) if part < 0 else part
        if where is not None:  # seen in another track: report where that detection is
            pos = where
        elif i >= 0:
            pos = a["position"][i]
        else:  # the drone's track is gone: report at its last sighting on the slot
            pos = self.last_pos[slot]
        return [FaultEvent(t, track_id, kind, float(pos[0]), float(pos[1]), float(pos[2]), detail)]

    # ------------------------------------------------------------- vanish
    def _vanish(self, a, rows, t, P) -> list[FaultEvent]:
        """Slots seen at their usual rate, now silent improbably long while their neighbours on the
        sensor's image are seen and nothing planned stands in front of them."""
        cfg, o = self.cfg, self.owner
        frames_seen = np.maximum((t - self.first_on) / max(self.dt, 1e-3) + 1.0 - self.silent, 1.0)
        cand = np.flatnonzero((self.silent >= cfg.vanish_frames) & ~self.done & (self.track >= 0)
                              & (self.on_frames >= cfg.vanish_frames) & np.isfinite(self.first_on))
        if len(cand) == 0:
            return []
        p = cfg.vanish_miss_probability
        if p > 0:
            rate = np.clip(self.on_frames[cand] / frames_seen[cand], 1e-6, 1 - 1e-12)
            cand = cand[self.silent[cand] * np.log1p(-rate) < np.log(p)]
        # its track (if still there) must be unseen too: a track seen off the plan is for the other tests
        ok = []
        for s in cand.tolist():
            j = self._track_index(a, self.track[s])
            if j < 0 or a["misses"][j] >= cfg.vanish_frames:
                ok.append(s)
        cand = np.asarray(ok, np.int64)
        if len(cand) == 0:
            return []
        # neighbours on the sensor's image at about its range: seen since it went silent, on every
        # side of it (a pole or a tree that hides it hides its neighbours on that side too)
        rng = np.linalg.norm(P, axis=1)
        U = P / np.maximum(rng, 1e-9)[:, None]
        tree = cKDTree(U)
        events = []
        for s in cand.tolist():
            nb = np.asarray([n for n in tree.query_ball_point(U[s], cfg.vanish_neighbour_m / max(rng[s], 1e-9))
                             if n != s and abs(rng[n] - rng[s]) <= cfg.vanish_neighbour_m], np.int64)
            if len(nb) < 3:
                continue
            seen = self.silent[nb] < self.silent[s]
            if seen.mean() < cfg.vanish_seen_share or not self._surrounded(U[s], U[nb[seen]]):
                continue
            if cfg.vanish_shadow_m > 0 and o._shadowed(P[s][None], P[np.arange(self.count) != s])[0]:
                continue
            if not self._in_sight(s, U[s], rng[s], t - self.silent[s] * self.dt):
                continue
            events += self._report("vanish", a, self._track_index(a, self.track[s]), s, t,
                                   f"plan drone {s} unseen for {self.silent[s]} frames while "
                                   f"{int(seen.sum())}/{len(nb)} of its neighbours were seen")
        return events

    def _in_sight(self, slot: int, u: np.ndarray, rng: float, since: float) -> bool:
        """Whether something else at about ``rng`` was detected along direction ``u`` since
        ``since``: the line of sight to there is open (a tree or a pole hides everything behind
        it, and the detector never sees clutter: it is cut before tracking)."""
        radius = 0.5 * self.cfg.vanish_neighbour_m
        for ts, U, R, S in self.sightings:
            if ts < since or len(R) == 0:
                continue
            close = (np.abs(R - rng) <= self.cfg.vanish_neighbour_m) & (U @ u >= np.cos(radius / max(rng, 1e-9))) \
                & (S != slot)
            if close.any():
                return True
        return False

    @staticmethod
    def _surrounded(u: np.ndarray, others: np.ndarray) -> bool:
        """Whether directions ``others`` [n, 3] lie on all four sides of ``u`` on the image."""
        side = np.cross(u, [0.0, 0.0, 1.0])
        side /= max(np.linalg.norm(side), 1e-12)
        up = np.cross(side, u)
        d = others - u
        x, y = d @ side, d @ up
        return bool((x > 0).any() and (x < 0).any() and (y > 0).any() and (y < 0).any())


def _as_arrays(tracks) -> dict:
    if isinstance(tracks, dict):  # Tracker.step's arrays
        return tracks
    arrays = getattr(tracks, "arrays", None)
    if arrays:
        return arrays
    tracks = list(tracks)
    out = {
        "track_id": np.array([tr.track_id for tr in tracks], np.int64),
        "state": np.array([tr.state for tr in tracks], "<U9"),
        "position": np.array([tr.position for tr in tracks], np.float64).reshape(-1, 3),
        "velocity": np.array([tr.velocity for tr in tracks], np.float64).reshape(-1, 3),
        "label": np.array([tr.label for tr in tracks], "<U7"),
        "hits": np.array([tr.hits for tr in tracks], np.int64),
        "misses": np.array([tr.misses for tr in tracks], np.int64),
        "age": np.array([tr.age for tr in tracks], np.int64),
    }
    if tracks and all(getattr(tr, "measurement", None) is not None for tr in tracks):
        out["measurement"] = np.array([tr.measurement for tr in tracks], np.float64).reshape(-1, 3)
    return out


class _quiet:
    """Silences numpy's 'All-NaN slice' warning of nanmedian (NaN is the intended answer)."""

    def __enter__(self):
        import warnings

        self._ctx = warnings.catch_warnings()
        self._ctx.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc):
        return self._ctx.__exit__(*exc)
