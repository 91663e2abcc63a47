"""Fault events from tracks: a drone falls, drifts, freezes, vanishes, or splits (loses a part).

`FaultDetector.update` runs once per frame on the tracker's output and raises each kind at most
once per track. Every test is a vectorised condition over all tracks that must hold for
``sustain_frames`` consecutive frames (noise spikes do not fire):

- fall: sinking faster than ``fall_speed_mps`` (beyond the plan), or a sudden downward
  acceleration: a least-squares fit of the raw detections' heights (minus the plan's) to "steady
  motion, then accelerating down from an onset in the last ``fall_window_s``" finds at least
  ``fall_accel_mps2`` at ``fall_sigma`` standard errors, while the track sinks.
- drift: with a plan, off its planned slot by ``drift_m`` (or by ``drift_early_m`` while moving off
  it at ``drift_speed_mps`` under its own power); without, moved ``drift_m`` further than its
  neighbours within ``drift_window_s`` while those moved alike (a formation holding or moving as
  one; during a morph, where neighbours part ways, a drift cannot be told from the choreography).
- freeze: with a plan, slower than ``freeze_ratio`` of its slot's moving plan and ``freeze_lag_m``
  behind it; without, stopped (speed over the last second) for ``freeze_s`` while its neighbours
  move (a lone track: stopped after moving).
- vanish: a confirmed track missed ``vanish_frames`` frames (or deleted) while most of its
  neighbours are still seen, so the region is in view.
- split: a new track born within ``split_radius_m`` of a confirmed one that then moves
  ``split_min_separation_m`` away from it within ``split_window_s``.

A track is tied to a plan drone (``plan.positions(t) -> [drones, 3]``) once, when it is confirmed:
optimal assignment to the free planned slots nearby. Birds never raise faults.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from liswarm.config import FaultConfig
from liswarm.errors import InputError
from liswarm.tracking.assign import assign_components

__all__ = ["FAULT_KINDS", "FaultDetector", "FaultEvent"]

FAULT_KINDS = ("fall", "drift", "freeze", "vanish", "split")
_HISTORY = 40  # frames of state kept per track (covers drift_window_s = 3 s at up to 13 Hz)
_NEIGHBOURS = 8
_SPLIT_GROWTH_M = 0.25  # a part must have moved at least this much further from its parent
_SPEED_WINDOW_S = 1.0  # speed over this window tells "stopped" from "moving" (no plan)
_SETTLE_S = 1.0  # a filter needs about this long after birth before its velocity is trustworthy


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
        self._plan_taken = np.zeros(0, bool)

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
        cfg = self.config
        events: list[FaultEvent] = []
        events += self._deleted(a, t)
        rows = self._rows(a, t)
        hit = a["misses"] == 0
        # a track's first second carries its birth's unknown velocity (and start-up duplicates)
        settled = t - self._born_t[rows] >= _SETTLE_S - 1e-9
        watched = (a["state"] != "tentative") & (a["label"] != "bird") & settled
        fresh = watched & hit  # only a frame with a measurement brings evidence
        plan_pos = plan_vel = None
        if self.plan is not None:
            plan_pos, plan_vel = self._plan_state(t)
            self._claim_slots(a, rows, watched, plan_pos)
        self._record(a, rows, t, hit, plan_pos, plan_vel)
        self._frame += 1

        fall, sudden, sinking, fall_detail = self._fall(a, rows, t, plan_pos, plan_vel, fresh)
        drift, drift_detail = self._drift(a, rows, t, plan_pos, plan_vel)
        freeze, freeze_detail = self._freeze(a, rows, t, plan_pos, plan_vel)
        for kind, cond, detail in (("fall", fall, fall_detail), ("drift", drift, drift_detail),
                                   ("freeze", freeze, freeze_detail)):
            counter = self._count[kind]
            # a coasting track keeps its count (no new evidence either way)
            counter[rows] = np.where(fresh & cond, counter[rows] + 1, np.where(fresh, 0, counter[rows]))
            due = fresh & (counter[rows] >= cfg.sustain_frames)
            if kind == "fall":  # the onset fit already weighs a window of detections
                due |= fresh & sudden
            if kind in ("drift", "freeze"):  # a falling drone also leaves its plan: one cause, one event
                due &= ~self._raised["fall"][rows] & ~sinking
            if kind == "drift":  # a frozen drone leaves its moving slot too: freeze tells it
                due &= ~self._raised["freeze"][rows] & ~freeze
            events += self._raise(kind, a, rows, due, t, detail)
        events += self._vanish(a, rows, t)
        events += self._split(a, rows, t)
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
        self._plan_z = g("_plan_z", np.nan, (_HISTORY,))  # the plan's height then (NaN: untied)
        self._born_t = g("_born_t", np.nan)
        self._parent = g("_parent", np.int64(-1))
        self._parent_gap = g("_parent_gap", np.nan)
        self._plan_slot = g("_plan_slot", np.int64(-1))
        self._stopped_since = g("_stopped_since", np.nan)
        self._moved_t = g("_moved_t", -np.inf)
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
        if new:
            self._find_parents(a, rows, np.asarray(new, np.int64), t)
        return rows

    def _reset(self, row: int) -> None:
        self._hist_t[row] = np.nan
        self._meas_t[row] = np.nan
        self._parent[row] = -1
        self._parent_gap[row] = np.nan
        self._plan_slot[row] = -1
        self._stopped_since[row] = np.nan
        self._moved_t[row] = -np.inf
        for kind in FAULT_KINDS:
            self._count[kind][row] = 0
            self._raised[kind][row] = False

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

    def _deleted(self, a: dict, t: float) -> list[FaultEvent]:
        """Tracks gone since the last frame: a confirmed one that was coasting has vanished."""
        if self._prev is None:
            return []
        prev = self._prev
        gone = ~np.isin(prev["track_id"], a["track_id"])
        events = []
        if gone.any():
            rows = prev["rows"][gone]
            due = (prev["state"][gone] == "lost") & (prev["label"][gone] != "bird") & ~self._raised["vanish"][rows] \
                & (prev["hits"][gone] >= self.config.vanish_frames) \
                & self._unlikely_gap(prev["hits"][gone], prev["age"][gone], prev["misses"][gone] + 1)
            if self.config.vanish_shadow_m > 0 and due.any():
                where = np.flatnonzero(due)
                due[where] = ~self._shadowed(prev["position"][gone][where], prev["position"][~gone]
                                             if (~gone).any() else np.zeros((0, 3)))
            sub = {k: prev[k][gone] for k in ("track_id", "position")}
            events = self._raise("vanish", sub, rows, due, t, lambda i: "track deleted while unseen")
            for track_id, row in zip(prev["track_id"][gone].tolist(), rows.tolist()):
                del self._slot[track_id]
                self._free.append(row)
                slot = self._plan_slot[row]
                if slot >= 0:
                    self._plan_taken[slot] = False
        return events

    def _record(self, a, rows, t, hit, plan_pos, plan_vel) -> None:
        """Appends this frame's filtered state and raw detection to each track's history."""
        column = self._frame % _HISTORY
        self._hist_t[rows, column] = t
        self._hist_p[rows, column] = a["position"]
        self._hist_v[rows, column] = a["velocity"]
        meas = a.get("measurement")
        meas_t = a.get("measurement_time")
        if meas is None:  # plain Track objects without raw detections: the filter state stands in
            meas = np.where(hit[:, None], a["position"], np.nan)
        if meas_t is None:
            meas_t = np.where(hit, t, np.nan)
        self._meas_t[rows, column] = meas_t
        self._meas_z[rows, column] = meas[:, 2]
        plan_z = np.full(len(rows), np.nan)
        slot = self._plan_slot[rows]
        if plan_pos is not None and (slot >= 0).any():
            tied = slot >= 0
            plan_z[tied] = plan_pos[slot[tied], 2] + plan_vel[slot[tied], 2] * (meas_t[tied] - t)
        self._plan_z[rows, column] = plan_z

    # --------------------------------------------------------------------- plan
    def _plan_state(self, t: float):
        h = 0.05
        pos = np.asarray(self.plan.positions(t), np.float64)
        vel = (np.asarray(self.plan.positions(t + h)) - np.asarray(self.plan.positions(t - h))) / (2 * h)
        if len(self._plan_taken) != len(pos):
            self._plan_taken = np.zeros(len(pos), bool)
        return pos, vel

    def _claim_slots(self, a, rows, watched, plan_pos) -> None:
        """Ties newly confirmed tracks to the nearest free planned slots (one to one)."""
        need = np.flatnonzero(watched & (self._plan_slot[rows] < 0) & (a["misses"] == 0))
        free = np.flatnonzero(~self._plan_taken)
        if len(need) == 0 or len(free) == 0:
            return
        tree = cKDTree(plan_pos[free])
        k = min(_NEIGHBOURS, len(free))
        dist, idx = tree.query(a["position"][need], k=k, distance_upper_bound=self.config.drift_m)
        dist, idx = dist.reshape(len(need), k), idx.reshape(len(need), k)
        ok = np.isfinite(dist)
        r = np.repeat(np.arange(len(need)), k)[ok.ravel()]
        c = idx.ravel()[ok.ravel()]
        mr, mc = assign_components(r, c, dist.ravel()[ok.ravel()] ** 2, len(need), len(free))
        self._plan_slot[rows[need[mr]]] = free[mc]
        self._plan_taken[free[mc]] = True

    # ------------------------------------------------------------------ checks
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

    def _fall(self, a, rows, t, plan_pos, plan_vel, fresh):
        cfg = self.config
        vz = a["velocity"][:, 2].copy()
        slot = self._plan_slot[rows]
        if plan_pos is not None:
            tied = slot >= 0
            vz[tied] -= plan_vel[slot[tied], 2]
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

        Per onset τ the heights e(t_i) (raw detections, minus the plan where tied) are fitted by
        least squares to b + c·(t_i - τ) - a·½·max(t_i - τ, 0)²; the onset with the largest
        z-score of ``a`` wins. Vectorised over the candidate tracks and their history.
        """
        cfg = self.config
        T = self._meas_t[rows]
        plan = self._plan_z[rows]
        tied = (self._plan_slot[rows] >= 0)[:, None]
        E = np.where(tied, self._meas_z[rows] - plan, self._meas_z[rows])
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

    def _drift(self, a, rows, t, plan_pos, plan_vel):
        cfg = self.config
        count = len(rows)
        cond = np.zeros(count, bool)
        off = np.full(count, np.nan)
        tied = self._plan_slot[rows] >= 0 if plan_pos is not None else np.zeros(count, bool)
        if tied.any() and cfg.drift_reclaim_m > 0:
            self._reclaim_slots(a, rows, np.flatnonzero(tied), plan_pos)
        slot = self._plan_slot[rows]
        if tied.any():
            r = a["position"][tied] - plan_pos[slot[tied]]
            rv = a["velocity"][tied] - plan_vel[slot[tied]]
            dist = np.linalg.norm(r, axis=1)
            away = np.einsum("nd,nd->n", rv, r) / np.maximum(dist, 1e-9)  # speed away from the slot
            off[tied] = dist
            # early: already off and moving away under its own power (a frozen drone, left behind
            # by its slot, is for the freeze test)
            moving = np.linalg.norm(a["velocity"][tied], axis=1) > cfg.freeze_stop_mps
            cond[tied] = (dist > cfg.drift_m) | ((dist > cfg.drift_early_m) & (away > cfg.drift_speed_mps) & moving)
        free = np.flatnonzero(~tied)
        if len(free):
            # without a plan: moved drift_m further than its neighbours over drift_window_s, while
            # those moved alike (a formation holding or moving as one; during a morph, where
            # neighbours part ways, nothing can tell a drift from the choreography)
            p_ref, _, _ = self._reference(rows[free], t, cfg.drift_window_s)
            disp = np.full((count, 3), np.nan)
            disp[free] = a["position"][free] - p_ref
            cand = free[np.linalg.norm(np.nan_to_num(disp[free]), axis=1) > cfg.drift_m]
            if len(cand):  # only candidates pay for the neighbour query
                near = self._neighbour_values(a, cand, disp)
                with np.errstate(all="ignore"), _quiet():
                    med = np.nanmedian(near, axis=1)
                    spread = np.nanmedian(np.linalg.norm(near - med[:, None, :], axis=2), axis=1)
                rel = np.linalg.norm(disp[cand] - med, axis=1)
                off[cand] = rel
                cond[cand] = (rel > cfg.drift_m) & (spread < 0.25 * cfg.drift_m)
        return cond, lambda i: f"{off[i]:.2f} m off its {'plan' if tied[i] else 'steady motion'}"

    def _reclaim_slots(self, a, rows, tied, plan_pos) -> None:
        """Re-ties a track that sits on another planned slot than its own to that slot.

        With sparse returns a track can hop onto a neighbour drone; it then is ``spacing`` off its
        own slot yet exactly on another one: that is an identity change, not a drift. A track
        seen this frame, farther than ``drift_early_m`` from its slot and within
        ``drift_reclaim_m`` of another one, takes the other (whose old track, if any, is untied
        and claims a slot afresh).
        """
        cfg = self.config
        seen = tied[a["misses"][tied] == 0]
        if len(seen) == 0:
            return
        own = self._plan_slot[rows[seen]]
        off = np.linalg.norm(a["position"][seen] - plan_pos[own], axis=1)
        seen, own = seen[off > cfg.drift_early_m], own[off > cfg.drift_early_m]
        if len(seen) == 0:
            return
        dist, near = cKDTree(plan_pos).query(a["position"][seen], distance_upper_bound=cfg.drift_reclaim_m)
        hop = np.isfinite(dist) & (near != own)
        if not hop.any():
            return
        # one track per slot: the nearest claimant wins
        order = np.argsort(dist[hop])
        movers, targets, old = seen[hop][order], near[hop][order], own[hop][order]
        _, first = np.unique(targets, return_index=True)
        movers, targets, old = movers[first], targets[first], old[first]
        holder = np.isin(self._plan_slot, targets)
        self._plan_slot[holder] = -1
        self._plan_taken[old] = False
        self._plan_slot[rows[movers]] = targets
        self._plan_taken[targets] = True

    def _freeze(self, a, rows, t, plan_pos, plan_vel):
        cfg = self.config
        count = len(rows)
        speed = np.linalg.norm(a["velocity"], axis=1)
        cond = np.zeros(count, bool)
        ref = np.full(count, np.nan)
        slot = self._plan_slot[rows]
        tied = slot >= 0 if plan_vel is not None else np.zeros(count, bool)
        if tied.any():
            v_plan = plan_vel[slot[tied]]
            plan_speed = np.linalg.norm(v_plan, axis=1)
            ref[tied] = plan_speed
            # a frozen drone falls behind its slot along the planned direction (a lagging filter hardly)
            behind = -np.einsum("nd,nd->n", a["position"][tied] - plan_pos[slot[tied]], v_plan) / np.maximum(plan_speed, 1e-9)
            cond[tied] = (plan_speed >= cfg.freeze_move_mps) & (speed[tied] <= cfg.freeze_ratio * plan_speed) \
                & (behind >= cfg.freeze_lag_m)
        # without a plan: remember since when it stands still, and when it last moved, by its
        # displacement over the last second (the filter's velocity is too noisy to call "stopped")
        p_ref, _, t_ref = self._reference(rows, t, _SPEED_WINDOW_S)
        wspeed = np.linalg.norm(a["position"] - p_ref, axis=1) / np.maximum(t - t_ref, 1e-9)
        with np.errstate(invalid="ignore"):
            stopped = wspeed <= cfg.freeze_stop_mps
            self._moved_t[rows[wspeed >= cfg.freeze_move_mps]] = t
        row_free = rows[~tied]
        since = self._stopped_since[row_free]
        self._stopped_since[row_free] = np.where(stopped[~tied], np.where(np.isnan(since), t, since), np.nan)
        long = np.zeros(count, bool)
        long[~tied] = (t - self._stopped_since[row_free]) >= cfg.freeze_s
        cand = np.flatnonzero(long)
        if len(cand):
            with np.errstate(all="ignore"), _quiet():
                med = np.nanmedian(self._neighbour_values(a, cand, wspeed[:, None])[:, :, 0], axis=1)
            moving = med >= cfg.freeze_move_mps
            lone = np.isnan(med) & (t - self._moved_t[rows[cand]] <= cfg.freeze_s + _SPEED_WINDOW_S + 0.5)
            ref[cand] = med
            speed[cand] = wspeed[cand]
            cond[cand] = moving | lone
        return cond, lambda i: (f"speed {speed[i]:.2f} m/s while {'its plan moves' if tied[i] else 'its neighbours move'}"
                                f" at {np.nan_to_num(ref[i]):.2f} m/s" if np.isfinite(ref[i]) else
                                f"stopped for {cfg.freeze_s:.1f} s after moving")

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

    def _neighbour_median(self, a, idx, values) -> np.ndarray:
        """Median of ``values`` over the other drone tracks within neighbour_radius_m (NaN: none)."""
        with np.errstate(all="ignore"), _quiet():
            return np.nanmedian(self._neighbour_values(a, idx, values), axis=1)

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
        share = self._neighbour_median(a, cand, seen)[:, 0]  # median of 0/1: most neighbours seen?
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

    def _raise(self, kind, a, rows, due, t, detail) -> list[FaultEvent]:
        due = due & ~self._raised[kind][rows]
        idx = np.flatnonzero(due)
        self._raised[kind][rows[idx]] = True
        pos = a["position"]
        return [FaultEvent(t, int(a["track_id"][i]), kind, float(pos[i, 0]), float(pos[i, 1]), float(pos[i, 2]),
                           detail(i)) for i in idx.tolist()]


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
