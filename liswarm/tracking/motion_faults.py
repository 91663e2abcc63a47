"""Fault tests without a show plan: the tracks' own motion, against their neighbours'.

See liswarm/tracking/faults.py for what each kind means here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree

from liswarm.tracking.fault_detector import (
    FAULT_KINDS, FaultDetector, FaultEvent, quiet_nan_warnings, shadowed, unlikely_gap,
)
from liswarm.tracking.history import TrackColumns, TrackHistory
from liswarm.tracking.track_frame import CONFIRMED, LOST, NOT_DRONE, TENTATIVE, TrackFrame
from liswarm.tracking.tracker import query_workers

__all__ = ["MotionFaultDetector"]

_NEIGHBOURS = 8
_SPLIT_GROWTH_M = 0.25  # a part must have moved at least this much further from its parent
_SPEED_WINDOW_S = 1.0  # speed over this window tells "stopped" from "moving"
_SETTLE_S = 1.0  # a filter needs about this long after birth before its velocity is trustworthy
_SUSTAINED = ("fall", "drift", "freeze")  # kinds whose condition must hold sustain_frames detections
_ONSET_LOOKBACK_S = 1.0  # the onset fit also reads this long before its onset window (the steady part)


@dataclass
class _Test:
    """One kind's condition per track this frame, and the event's line of evidence."""

    cond: np.ndarray  # [N] bool
    detail: Callable[[int], str]


class MotionFaultDetector(FaultDetector):
    """Fault events from the tracks' own motion (no show plan).

    Tests read settled tracks (``settle_hits`` detections, not tentative, not birds), each
    condition held for ``sustain_frames`` frames with a detection.

    Args:
        **settings: `liswarm.config.FaultConfig` fields by name (see `FaultDetector`).
    """

    def __init__(self, **settings):
        super().__init__(**settings)
        cfg = self.config
        # a reference state is looked up up to a quarter window beyond its window; the onset fit
        # reads the detections of its window and a second before
        window_s = max(1.25 * max(cfg.drift_window_s, _SPEED_WINDOW_S), cfg.fall_window_s + _ONSET_LOOKBACK_S)
        self.history = TrackHistory(window_s=window_s, kinds=FAULT_KINDS)
        self.state = self.history.attach(TrackColumns(
            parent=(np.int64(-1), ()),  # the track a new one may be a part of (-1: none)
            parent_gap=(np.nan, ()),  # … and how far from it it was born [m]
            stopped_since=(np.nan, ()),  # [s]
            moved_t=(-np.inf, ()),  # last time it moved [s]
            sustained=(np.int64(0), (len(_SUSTAINED),)),  # consecutive detections meeting each condition
        ))

    def _check(self, tracks: TrackFrame) -> list[FaultEvent]:
        t, history = tracks.time_s, self.history
        gone = history.gone(tracks)
        events = self._deleted(gone, t) if self.config.vanish_frames > 0 else []
        rows, new = history.assign(tracks)
        if len(new):
            self._find_parents(tracks, rows, new, t)
        history.record(tracks, rows)
        events += self._checks(tracks, rows, t)
        history.end_frame(tracks, rows, gone)
        return events

    def _raise(self, kind, tracks: TrackFrame, rows, due, t, detail) -> list[FaultEvent]:
        reported = self.history.reported(kind)
        due = due & ~reported[rows]
        idx = np.flatnonzero(due)
        reported[rows[idx]] = True
        pos = tracks.position
        return [FaultEvent(t, int(tracks.track_id[i]), kind, float(pos[i, 0]), float(pos[i, 1]), float(pos[i, 2]),
                           detail(i)) for i in idx.tolist()]

    def _checks(self, tracks: TrackFrame, rows, t) -> list[FaultEvent]:
        cfg, reported = self.config, self.history.reported
        hit = tracks.misses == 0
        settled = (t - self.history.rows.born_t[rows] >= _SETTLE_S - 1e-9) & (tracks.hits >= cfg.settle_hits)
        watched = (tracks.state != TENTATIVE) & ~np.isin(tracks.label, NOT_DRONE) & settled
        fresh = watched & hit  # only a frame with a detection brings evidence
        events: list[FaultEvent] = []
        fall, sudden, sinking = self._fall(tracks, rows, t, fresh)
        tests = {"fall": fall, "drift": self._drift(tracks, rows, t), "freeze": self._freeze(tracks, rows, t)}
        for j, kind in enumerate(_SUSTAINED):
            cond, counter = tests[kind].cond, self.state.sustained[:, j]
            # a coasting track keeps its count (no new evidence either way)
            counter[rows] = np.where(fresh & cond, counter[rows] + 1, np.where(fresh, 0, counter[rows]))
            due = fresh & (counter[rows] >= cfg.sustain_frames)
            if kind == "fall":  # the onset fit already weighs a window of detections
                due |= fresh & sudden
            if kind in ("drift", "freeze"):  # a falling drone also leaves its formation: one cause, one event
                due &= ~reported("fall")[rows] & ~sinking
            if kind == "drift":
                due &= ~reported("freeze")[rows] & ~tests["freeze"].cond
            events += self._raise(kind, tracks, rows, due, t, tests[kind].detail)
        if cfg.vanish_frames > 0:
            events += self._vanish(tracks, rows, t)
        events += self._split(tracks, rows, t)
        return events

    def _find_parents(self, tracks: TrackFrame, rows, new, t) -> None:
        """A new track born next to a confirmed, currently seen track may be a part of it."""
        settled = t - self.history.rows.born_t[rows] >= _SETTLE_S - 1e-9
        cand = np.flatnonzero((tracks.state == CONFIRMED) & ~np.isin(tracks.label, NOT_DRONE) & settled)
        if len(cand) == 0:
            return
        tree = cKDTree(tracks.position[cand])
        dist, idx = tree.query(tracks.position[new], k=1, distance_upper_bound=self.config.split_radius_m)
        ok = np.isfinite(dist)
        self.state.parent[rows[new[ok]]] = tracks.track_id[cand[idx[ok]]]
        self.state.parent_gap[rows[new[ok]]] = dist[ok]

    def _deleted(self, gone: np.ndarray, t: float) -> list[FaultEvent]:
        """Tracks gone since the last frame: a confirmed one that was coasting has vanished."""
        if not gone.any():
            return []
        cfg, prev = self.config, self.history.previous
        rows = self.history.previous_rows[gone]
        lost = prev.select(gone)
        due = (lost.state == LOST) & ~np.isin(lost.label, NOT_DRONE) \
            & ~self.history.reported("vanish")[rows] \
            & (lost.hits >= cfg.vanish_frames) \
            & unlikely_gap(lost.hits, lost.age, lost.misses + 1, cfg.vanish_miss_probability)
        if cfg.vanish_shadow_m > 0 and due.any():
            where = np.flatnonzero(due)
            due[where] = ~shadowed(lost.position[where], prev.position[~gone] if (~gone).any() else np.zeros((0, 3)),
                                   cfg.vanish_shadow_m)
        return self._raise("vanish", lost, rows, due, t, lambda i: "track deleted while unseen")

    # ------------------------------------------------------------- the tests
    def _fall(self, tracks: TrackFrame, rows, t, fresh):
        """The fall test, whether the onset fit alone decides it (``sudden``), and who sinks."""
        cfg = self.config
        vz = tracks.velocity[:, 2]
        accel = np.full(len(rows), np.nan)
        zscore = np.full(len(rows), np.nan)
        sinking = vz < -cfg.fall_min_speed_mps
        cand = np.flatnonzero(fresh & sinking)  # the fit runs on these few only
        if len(cand):
            accel[cand], zscore[cand] = self._fit_onset(rows[cand], t)
        with np.errstate(invalid="ignore"):
            sudden = (accel >= cfg.fall_accel_mps2) & (zscore >= cfg.fall_sigma) & sinking
            cond = vz < -cfg.fall_speed_mps

        def detail(i):
            return f"sinking at {-vz[i]:.1f} m/s" + (f", accelerating down at {accel[i]:.1f} m/s²"
                                                      if np.isfinite(accel[i]) else "")

        return _Test(cond, detail), sudden, sinking

    def _fit_onset(self, rows, t):
        """Best downward acceleration (and its z-score) of an onset in the last fall_window_s.

        Per onset τ the raw detections' heights e(t_i) are fitted by least squares to
        b + c·(t_i - τ) - a·½·max(t_i - τ, 0)²; the onset with the largest z-score of ``a`` wins.
        Vectorised over the candidate tracks and their history.
        """
        cfg = self.config
        T = self.history.ring.meas_t[rows]
        E = self.history.ring.meas_z[rows]
        valid = np.isfinite(T) & np.isfinite(E) & (T >= t - cfg.fall_window_s - _ONSET_LOOKBACK_S)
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

    def _drift(self, tracks: TrackFrame, rows, t) -> _Test:
        """Moved drift_m further than its neighbours over drift_window_s, while those moved alike
        (a formation holding or moving as one; during a morph, where neighbours part ways,
        nothing can tell a drift from the choreography)."""
        cfg = self.config
        count = len(rows)
        cond = np.zeros(count, bool)
        off = np.full(count, np.nan)
        p_ref, _, _ = self.history.reference(rows, t, cfg.drift_window_s, settle_s=_SETTLE_S)
        disp = tracks.position - p_ref
        cand = np.flatnonzero(np.linalg.norm(np.nan_to_num(disp), axis=1) > cfg.drift_m)
        if len(cand):  # only candidates pay for the neighbour query
            near = self._neighbour_values(tracks, cand, disp)
            with np.errstate(all="ignore"), quiet_nan_warnings():
                med = np.nanmedian(near, axis=1)
                spread = np.nanmedian(np.linalg.norm(near - med[:, None, :], axis=2), axis=1)
            rel = np.linalg.norm(disp[cand] - med, axis=1)
            off[cand] = rel
            cond[cand] = (rel > cfg.drift_m) & (spread < 0.25 * cfg.drift_m)
        return _Test(cond, lambda i: f"{off[i]:.2f} m off its steady motion")

    def _freeze(self, tracks: TrackFrame, rows, t) -> _Test:
        """Stopped for freeze_s while its neighbours move (a lone track: stopped after moving), by
        its displacement over the last second (the filter's velocity is too noisy to call "stopped")."""
        cfg, state = self.config, self.state
        count = len(rows)
        speed = np.linalg.norm(tracks.velocity, axis=1)
        cond = np.zeros(count, bool)
        ref = np.full(count, np.nan)
        p_ref, _, t_ref = self.history.reference(rows, t, _SPEED_WINDOW_S, settle_s=_SETTLE_S)
        wspeed = np.linalg.norm(tracks.position - p_ref, axis=1) / np.maximum(t - t_ref, 1e-9)
        with np.errstate(invalid="ignore"):
            stopped = wspeed <= cfg.freeze_stop_mps
            state.moved_t[rows[wspeed >= cfg.freeze_move_mps]] = t
        since = state.stopped_since[rows]
        state.stopped_since[rows] = np.where(stopped, np.where(np.isnan(since), t, since), np.nan)
        cand = np.flatnonzero((t - state.stopped_since[rows]) >= cfg.freeze_s)
        if len(cand):
            with np.errstate(all="ignore"), quiet_nan_warnings():
                med = np.nanmedian(self._neighbour_values(tracks, cand, wspeed[:, None])[:, :, 0], axis=1)
            moving = med >= cfg.freeze_move_mps
            lone = np.isnan(med) & (t - state.moved_t[rows[cand]] <= cfg.freeze_s + _SPEED_WINDOW_S + 0.5)
            ref[cand] = med
            speed[cand] = wspeed[cand]
            cond[cand] = moving | lone
        return _Test(cond, lambda i: (f"speed {speed[i]:.2f} m/s while its neighbours move at {ref[i]:.2f} m/s"
                                      if np.isfinite(ref[i]) else f"stopped for {cfg.freeze_s:.1f} s after moving"))

    def _neighbour_values(self, tracks: TrackFrame, idx, values) -> np.ndarray:
        """``values`` of the other drone tracks within neighbour_radius_m of each ``idx``,
        shape [len(idx), k, d], NaN where there is no neighbour."""
        pool = np.flatnonzero((tracks.state != TENTATIVE) & ~np.isin(tracks.label, NOT_DRONE))
        k = min(_NEIGHBOURS + 1, len(pool))
        if k < 2:
            return np.full((len(idx), 1, values.shape[1]), np.nan)
        dist, nb = cKDTree(tracks.position[pool]).query(tracks.position[idx], k=k,
                                                         distance_upper_bound=self.config.neighbour_radius_m,
                                                         workers=query_workers(len(idx)))
        dist, nb = dist.reshape(len(idx), k), nb.reshape(len(idx), k)
        ok = np.isfinite(dist)
        other = np.where(ok, pool[np.minimum(nb, len(pool) - 1)], -1)
        ok &= other != idx[:, None]
        return np.where(ok[:, :, None], values[np.maximum(other, 0)], np.nan)

    def _vanish(self, tracks: TrackFrame, rows, t) -> list[FaultEvent]:
        cfg = self.config
        gap = unlikely_gap(tracks.hits, tracks.age, tracks.misses, cfg.vanish_miss_probability)
        # a track seen at least as often as it is now missed was no flicker
        cand = np.flatnonzero((tracks.state == LOST) & (tracks.misses >= cfg.vanish_frames)
                              & ~np.isin(tracks.label, NOT_DRONE)
                              & (tracks.hits >= cfg.vanish_frames) & ~self.history.reported("vanish")[rows] & gap)
        if len(cand) == 0:
            return []
        if cfg.vanish_miss_probability > 0:  # sparse returns: a neighbour is "seen" while its gap is ordinary
            seen = (~gap).astype(np.float64)[:, None]
        else:
            seen = (tracks.misses == 0).astype(np.float64)[:, None]
        with np.errstate(all="ignore"), quiet_nan_warnings():  # median of 0/1: most neighbours seen?
            share = np.nanmedian(self._neighbour_values(tracks, cand, seen), axis=1)[:, 0]
        due = np.zeros(len(rows), bool)
        due[cand] = np.isnan(share) | (share >= 0.5)
        if cfg.vanish_shadow_m > 0 and due.any():
            where = np.flatnonzero(due)
            due[where] = ~shadowed(tracks.position[where], tracks.position, cfg.vanish_shadow_m)
        return self._raise("vanish", tracks, rows, due, t, lambda i: f"unseen for {tracks.misses[i]} frames")

    def _split(self, tracks: TrackFrame, rows, t) -> list[FaultEvent]:
        cfg, born_t = self.config, self.history.rows.born_t
        parent = self.state.parent[rows]
        young = (parent >= 0) & (t - born_t[rows] <= cfg.split_window_s) & (tracks.hits >= 2) \
            & ~np.isin(tracks.label, NOT_DRONE) & ~self.history.reported("split")[rows]
        cand = np.flatnonzero(young)
        if len(cand) == 0:
            return []
        present = np.flatnonzero(np.isin(tracks.track_id, parent[cand]))
        index_of = dict(zip(tracks.track_id[present].tolist(), present.tolist()))
        due = np.zeros(len(rows), bool)
        sep = np.full(len(rows), np.nan)
        for i in cand.tolist():  # only young tracks next to a parent: a handful per frame
            j = index_of.get(int(parent[i]))
            if j is None:
                continue
            sep[i] = float(np.linalg.norm(tracks.position[i] - tracks.position[j]))
            # a part moves away from where it was born; a neighbour or a duplicate does not
            due[i] = (sep[i] >= cfg.split_min_separation_m) \
                & (sep[i] - self.state.parent_gap[rows[i]] >= _SPLIT_GROWTH_M)
        return self._raise("split", tracks, rows, due, t, lambda i: f"part of track {parent[i]}, {sep[i]:.2f} m "
                           f"away after {t - born_t[rows[i]]:.2f} s")
