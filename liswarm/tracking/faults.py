"""Fault events from tracks: a drone falls, drifts, freezes, vanishes, or splits (loses a part).

`FaultDetector.update` runs once per frame on the tracker's output and reports each drone's
fault once. Far drones return a point only every few frames, so a track coasts most of the time:
every test decides on detections (a track's ``measurement`` of the frame), never on the filter's
coasting prediction, and waits for as many detections as the kind needs to be told from noise.

With a show plan (``plan.positions(t) -> [drones, 3]``; tests in liswarm/tracking/plan_faults.py),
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


import numpy as np
from scipy.spatial import cKDTree

from liswarm.config import FaultConfig
from liswarm.errors import InputError
from liswarm.tracking.fault_events import FAULT_KINDS, FaultEvent, _RUN, quiet_nan_warnings
from liswarm.tracking.plan_faults import PlanSlots
from liswarm.tracking.tracker import TrackList, query_workers

__all__ = ["FAULT_KINDS", "FaultDetector", "FaultEvent"]

_HISTORY = 40  # frames of state kept per track (covers drift_window_s = 3 s at up to 13 Hz)
_NEIGHBOURS = 8
_SPLIT_GROWTH_M = 0.25  # a part must have moved at least this much further from its parent
_SPEED_WINDOW_S = 1.0  # speed over this window tells "stopped" from "moving" (no plan)
_SETTLE_S = 1.0  # a filter needs about this long after birth before its velocity is trustworthy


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
        # track id -> row of the per-track state below, as two arrays sorted by id (a dict lookup
        # per track per frame was a third of this stage at 15,000 tracks)
        self._known_ids = np.zeros(0, np.int64)
        self._known_rows = np.zeros(0, np.int64)
        self._free: list[int] = []
        self._col_t = np.full(_HISTORY, np.nan)  # frame time written to each history column
        self._grow(256)
        self._frame = 0
        self._prev: dict | None = None  # last frame's tracks (to see deletions)
        self._slots = None if plan is None else PlanSlots(self)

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
        ids = np.asarray(a["track_id"], np.int64)
        where = np.searchsorted(self._known_ids, ids)
        known = np.zeros(len(ids), bool)
        if len(self._known_ids):
            known = self._known_ids[np.minimum(where, len(self._known_ids) - 1)] == ids
        new = np.flatnonzero(~known)
        if len(new):
            if len(np.unique(ids[new])) < len(new):
                raise InputError("faults: a frame lists the same track_id twice")
            if len(new) > len(self._free):
                self._grow(max(2 * self._capacity, self._capacity + len(new)))
            taken = np.asarray(self._free[-len(new):][::-1], np.int64)  # the rows list.pop() would give
            del self._free[-len(new):]
            self._reset(taken)
            self._born_t[taken] = t
            order = np.argsort(ids[new])
            at = np.searchsorted(self._known_ids, ids[new][order])  # keeps the ids sorted
            self._known_ids = np.insert(self._known_ids, at, ids[new][order])
            self._known_rows = np.insert(self._known_rows, at, taken[order])
            where = np.searchsorted(self._known_ids, ids)
        rows = self._known_rows[where]
        if len(new) and self._slots is None:
            self._find_parents(a, rows, new, t)
        return rows

    def row_of(self, track_id: int) -> int:
        """The state row of a track seen in this frame."""
        return int(self._known_rows[np.searchsorted(self._known_ids, track_id)])

    def _reset(self, rows: np.ndarray) -> None:
        self._hist_t[rows] = np.nan
        self._meas_t[rows] = np.nan
        self._parent[rows] = -1
        self._parent_gap[rows] = np.nan
        self._stopped_since[rows] = np.nan
        self._moved_t[rows] = -np.inf
        self._tie[rows] = self._cand[rows] = -1
        self._cand_n[rows] = self._run_n[rows] = 0
        self._stray[rows] = False
        for kind in FAULT_KINDS:
            self._count[kind][rows] = 0
            self._raised[kind][rows] = False

    def _gone(self, a: dict) -> np.ndarray:
        """Which of last frame's tracks are no longer reported (deleted)."""
        if self._prev is None:
            return np.zeros(0, bool)
        return ~np.isin(self._prev["track_id"], a["track_id"])

    def _release(self, gone: np.ndarray) -> None:
        if not gone.any():
            return
        keep = ~np.isin(self._known_ids, self._prev["track_id"][gone])
        self._known_ids, self._known_rows = self._known_ids[keep], self._known_rows[keep]
        self._free += self._prev["rows"][gone].tolist()

    def _record(self, a, rows, t) -> None:
        """Appends this frame's filtered state and raw detection to each track's history."""
        column = self._frame % _HISTORY
        self._col_t[column] = t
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
        target = t - window
        # A row holds every frame since its birth (a track missing from a frame is released and
        # comes back as a new row), NaN before, so the column nearest the target is the frame's
        # for every row; a row born after that frame would find its own nearest at its birth,
        # which the settle test below rejects anyway: NaN (no reference) either way.
        gap_all = np.abs(np.where(np.isnan(self._col_t), np.inf, self._col_t) - target)
        col = int(np.argmin(gap_all))
        ht = self._hist_t[rows, col]
        gap = np.abs(np.where(np.isnan(ht), np.inf, ht) - target)
        # a reference from the track's first second would carry the birth's unknown velocity
        ok = (gap <= 0.25 * window) & (ht - self._born_t[rows] >= _SETTLE_S)
        p = np.where(ok[:, None], self._hist_p[rows, col], np.nan)
        v = np.where(ok[:, None], self._hist_v[rows, col], np.nan)
        return p, v, np.where(ok, ht, np.nan)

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
        with np.errstate(all="ignore"), quiet_nan_warnings():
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
            with np.errstate(all="ignore"), quiet_nan_warnings():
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
            with np.errstate(all="ignore"), quiet_nan_warnings():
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
                                                       distance_upper_bound=self.config.neighbour_radius_m,
                                                       workers=query_workers(len(idx)))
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
        with np.errstate(all="ignore"), quiet_nan_warnings():  # median of 0/1: most neighbours seen?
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


def _as_arrays(tracks) -> dict:
    from liswarm.tracking.track_frame import TrackFrame

    if isinstance(tracks, TrackList):
        tracks = tracks.track_frame if tracks.track_frame is not None else list(tracks)
    if isinstance(tracks, TrackFrame):
        return {"track_id": tracks.track_id, "state": tracks.state_names, "position": tracks.position,
                "velocity": tracks.velocity, "label": tracks.label_names, "hits": tracks.hits,
                "misses": tracks.misses, "age": tracks.age, "measurement": tracks.measurement,
                "measurement_time": tracks.measurement_time}
    if isinstance(tracks, dict):
        return tracks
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
