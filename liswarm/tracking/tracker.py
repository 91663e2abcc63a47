"""Multi-object tracker: batched Kalman filters, gated optimal assignment, track lifecycle.

One `Tracker.update` reads predict → associate → update → birth → death. Every step works on
arrays of all live tracks at once (no per-track Python on the hot path): gating is one k-d tree
over the detections searched within each track's own radius (the gate plus how far its speed
carries it over the spread of the frame's measurement times), and assignment solves the gated
graph component by component, the small ones in bulk (liswarm/tracking/assign.py); only the
rare larger components reach a per-component solver call. `Tracker.step` returns the frame as
a `TrackFrame` of arrays; `Track` objects are built only when asked for (`Tracker.tracks`, `update`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from liswarm.config import TrackConfig
from liswarm.errors import InputError
from liswarm.tracking.assign import assign_components
from liswarm.tracking.detections import LABELS, Detections
from liswarm.tracking.models import get_cost, get_motion_model
from liswarm.tracking.clutter import ClutterJudge
from liswarm.tracking.track_frame import CLUTTER, TrackFrame
from liswarm.tracking.track_table import TABLE_COLUMNS, history_table

__all__ = ["TABLE_COLUMNS", "Track", "TrackList", "Tracker", "TrackerBase", "query_workers"]

_NEIGHBOURS = 3  # detections looked up per track before an exact fallback query
_SWARM_NEIGHBOURS = 16  # nearest confirmed tracks whose velocities form the swarm prior
_PARALLEL_QUERIES = 4096  # k-d tree queries of at least this many points use every core
_SETTINGS = frozenset(f.name for f in dataclasses.fields(TrackConfig))


@dataclass(slots=True)
class Track:
    """One live track as reported for a frame (the filter state predicted to the frame time).

    Attributes:
        track_id: unique id, never reused.
        state: "tentative" (not yet confirmed_hits hits), "confirmed" (hit this frame) or
            "lost" (confirmed, missed this frame, coasting on its prediction).
        position: [m], shape (3,).
        velocity: [m/s], shape (3,).
        label: class smoothed over the track's history ("drone" | "bird" | "unknown"), or "clutter"
            (static structure, liswarm/tracking/clutter.py).
        score: share of the score-weighted votes that the label holds, in [0, 1].
        points: points of this frame's detection (0 when missed).
        hits: frames with a detection since birth.
        misses: consecutive frames without a detection.
        age: frames since birth (1 in the frame of birth).
        measurement: this frame's detection position [m], shape (3,) (NaN when missed).
    """

    track_id: int
    state: str
    position: np.ndarray
    velocity: np.ndarray
    label: str
    score: float
    points: int
    hits: int
    misses: int
    age: int
    measurement: np.ndarray | None = None


class TrackList(list):
    """A list of `Track` that also carries the same frame as a `TrackFrame` (``.track_frame``)."""

    track_frame: TrackFrame | None

    def __init__(self, tracks=(), track_frame: TrackFrame | None = None):
        super().__init__(tracks)
        self.track_frame = track_frame

    @classmethod
    def from_frame(cls, frame: TrackFrame | None) -> TrackList:
        """The `Track` objects of one `TrackFrame` (positions are row views)."""
        if frame is None or len(frame) == 0:
            return cls((), frame)
        columns = [frame.track_id.tolist(), frame.state_names.tolist(), list(frame.position), list(frame.velocity),
                   frame.label_names.tolist()] + [getattr(frame, name).tolist() for name in
                                                  ("score", "points", "hits", "misses", "age")] \
            + [list(frame.measurement)]
        return cls(map(Track, *columns), frame)


class TrackerBase:
    """`update` and `tracks` of a tracker whose ``step`` returns a `TrackFrame` and keeps it as
    ``_last`` (with ``_tracks = None``): `Tracker` and the plan-aided `PlanTracker` share them."""

    _last: TrackFrame
    _tracks: TrackList | None

    def update(self, detections: Detections, time_s: float, *, frame: int | None = None) -> TrackList:
        """Runs one frame and returns every live track, predicted to ``time_s``.

        Args:
            detections: this frame's detections; each row is filtered at its own ``time_s``.
            time_s: frame reference time (frame start) [s]; reported states are predicted to it.
            frame: frame index (default: one more than the last).
        """
        self.step(detections, time_s, frame=frame)
        return self.tracks

    @property
    def tracks(self) -> TrackList:
        """The last frame's live tracks as `Track` objects (built on first use after a `step`)."""
        if self._tracks is None:
            self._tracks = TrackList.from_frame(self._last)
        return self._tracks


class Tracker(TrackerBase):
    """Tracks detections over frames.

    Args:
        keep_history: record every frame's rows for `table()` (turn off for endless streams).
        **settings: any `liswarm.config.TrackConfig` field by name (the rest keep their
            defaults), e.g. ``Tracker(measurement_noise_m=0.05)``; `from_config` takes a whole
            `TrackConfig`.

    Attributes:
        config: the effective settings (`TrackConfig`).
    """

    def __init__(self, *, keep_history: bool = True, **settings):
        unknown = sorted(set(settings) - _SETTINGS)
        if unknown:
            raise InputError(f"track.{unknown[0]}: unknown setting (valid: {', '.join(sorted(_SETTINGS))})")
        self.config = config = TrackConfig(**settings)
        self.model = get_motion_model(config.motion_model)
        self.cost = get_cost(config.cost)
        _check(config)
        self.keep_history = keep_history
        self.frame = -1
        self._next_id = 0
        k = self.model.order
        self._ids = np.zeros(0, np.int64)
        self._x = np.zeros((0, k, 3))  # per-axis state: position, velocity, … (rows) × xyz
        self._P = np.zeros((0, k, k))  # covariance shared by the three axes
        self._t = np.zeros(0)  # time of the filter state [s] (last measurement or birth)
        self._q = np.zeros(0)  # process noise density of each track (scaled by the swarm's motion)
        self._hits = np.zeros(0, np.int64)
        self._misses = np.zeros(0, np.int64)
        self._age = np.zeros(0, np.int64)
        self._confirmed = np.zeros(0, bool)
        self._votes = np.zeros((0, len(LABELS)))
        self._points = np.zeros(0, np.int64)
        self._meas = np.zeros((0, 3))  # this frame's detection of each track (NaN: missed)
        self._meas_t = np.zeros(0)
        # static structure (liswarm/tracking/clutter.py): each track's detected box, first detection
        # time, detections touching background, and whether it was judged clutter (for good)
        self._lo, self._hi, self._size = np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3))
        self._first_t = np.zeros(0)
        self._touch = np.zeros(0, np.int64)
        self._clutter = np.zeros(0, bool)
        self._judge = ClutterJudge(static_m=config.clutter_static_m, min_seen_s=config.clutter_min_seen_s,
                                   min_detections=config.clutter_min_detections,
                                   contact_share=config.clutter_contact_share)
        self._history: list[TrackFrame] = []
        self._last: TrackFrame | None = None  # the last frame
        self._tracks: TrackList | None = TrackList()

    @classmethod
    def from_config(cls, config: TrackConfig | None = None, *, keep_history: bool = True) -> Tracker:
        """A tracker with the settings of ``config`` (default: `TrackConfig()`)."""
        settings = dataclasses.asdict(config) if config is not None else {}
        return cls(keep_history=keep_history, **settings)

    # ------------------------------------------------------------------ public
    def step(self, detections: Detections, time_s: float, *, frame: int | None = None) -> TrackFrame:
        """`update` without building `Track` objects (the fast path for thousands of tracks).

        Returns the frame as a `TrackFrame`, one row per live track; `FaultDetector.update` takes
        it as is.
        """
        if not isinstance(detections, Detections):
            raise InputError(f"tracker.update: expected Detections, got {type(detections).__name__}")
        self.frame = self.frame + 1 if frame is None else int(frame)
        time_s = float(time_s)
        det_t = detections.time_s
        # swarm prior: a drone of a show flies like its neighbours, so their mean velocity is a
        # pseudo-measurement of its own (new and long-unseen tracks learn it before gating)
        self._swarm_prior(time_s)
        # associate: gated pairs, each predicted to its detection's own time
        rows, cols, x_e, P_e, innov, cost = self._gate(detections)
        track_idx, det_idx = np.zeros(0, np.int64), np.zeros(0, np.int64)
        cfg = self.config
        if len(rows) and cfg.cascade_refresh and cfg.cascade_frames > 0 and cfg.swarm_radius_m > 0:
            track_idx, det_idx = self._refreshed_cascade(detections, time_s, rows, cols, x_e, P_e, innov, cost)
        elif len(rows):
            track_idx, det_idx = self._assign(rows, cols, cost, len(detections))
            edge = self._edge_lookup(rows, cols, track_idx, det_idx)
            self._correct(track_idx, x_e[edge], P_e[edge], innov[edge], det_t[det_idx])
        # lifecycle of the existing tracks
        hit = np.zeros(len(self._ids), bool)
        hit[track_idx] = True
        self._hits += hit
        self._misses = np.where(hit, 0, self._misses + 1)
        self._age += 1
        self._points = np.zeros(len(self._ids), np.int64)
        self._points[track_idx] = detections.points[det_idx]
        self._meas = np.full((len(self._ids), 3), np.nan)
        self._meas[track_idx] = detections.position[det_idx]
        self._meas_t = np.full(len(self._ids), np.nan)
        self._meas_t[track_idx] = det_t[det_idx]
        np.add.at(self._votes, (track_idx, _label_codes(detections.label[det_idx])),
                  _weights(detections.score[det_idx]))
        self._confirmed |= self._hits >= self.config.confirm_hits
        self._judge_clutter(detections, track_idx, det_idx)
        # death: tentative tracks give up fast, confirmed ones coast through gaps
        limit = np.where(self._confirmed, self.config.max_missed_frames, self.config.tentative_max_missed)
        self._keep(self._misses <= limit)
        # birth from every unassigned detection
        free = np.ones(len(detections), bool)
        free[det_idx] = False
        self._birth(detections, np.flatnonzero(free))
        tracks = self._report(time_s)
        if self.keep_history:
            self._history.append(tracks)
        self._last, self._tracks = tracks, None
        return tracks

    def table(self, *, states: tuple[str, ...] = ("confirmed", "lost"), backfill: bool = True,
              fill_gaps: bool = False) -> dict[str, np.ndarray]:
        """All recorded frames as CSV columns (`TABLE_COLUMNS`): rows of tracks in ``states``
        (`liswarm.tracking.track_table.history_table`, which says what ``backfill`` and ``fill_gaps`` do)."""
        return history_table(self._history, states=states, backfill=backfill, fill_gaps=fill_gaps)

    # ----------------------------------------------------------------- private
    def _gate(self, detections: Detections, subset: np.ndarray | None = None):
        """Gated (track, detection) pairs with predicted states, innovations and costs.

        ``subset``: only these track indices are gated (default: all).
        """
        k = self.model.order
        sub = np.arange(len(self._ids)) if subset is None else np.asarray(subset, np.int64)
        count, det_count = len(sub), len(detections)
        none = (np.zeros(0, np.int64),) * 2 + (np.zeros((0, k, 3)), np.zeros((0, k, k)), np.zeros((0, 3)), np.zeros(0))
        if count == 0 or det_count == 0:
            return none
        cfg = self.config
        det_t = detections.time_s
        t_ref = float(np.median(det_t))
        ref = self.model.propagate(self._x[sub], t_ref - self._t[sub])[:, 0]  # positions at the median measurement time
        # a detection measured away from t_ref may sit up to |v| * |t - t_ref| further away: with
        # constant velocity that bounds each track's own pairs exactly (its own speed); other
        # models take the fastest track's speed for all
        span = float(np.abs(det_t - t_ref).max())
        if k == 2:
            radius = cfg.gate_m + np.linalg.norm(self._x[sub, 1], axis=1) * span
        else:
            speed = np.linalg.norm(self._x[sub, 1], axis=1).max() if k > 1 else 0.0
            radius = np.full(count, cfg.gate_m + speed * span)
        rows, cols = _pairs_within(detections.position, ref, radius * (1.0 + 1e-9) + 1e-9)
        rows = sub[rows]  # local → track index
        # exact prediction of each pair to its detection's time, then the real gate
        dt = np.maximum(det_t[cols] - self._t[rows], 0.0)
        x_e, P_e = self.model.predict(self._x[rows], self._P[rows], dt, self._q[rows])
        innov = detections.position[cols] - x_e[:, 0, :]
        d2 = np.einsum("ed,ed->e", innov, innov)
        s = P_e[:, 0, 0] + cfg.measurement_noise_m**2
        gated = d2 <= cfg.gate_m**2
        if cfg.cost == "mahalanobis":
            gated &= d2 <= cfg.gate_sigma**2 * s
        cost = self.cost(d2, s)
        g = np.flatnonzero(gated)
        return rows[g], cols[g], x_e[g], P_e[g], innov[g], cost[g]

    def _swarm_prior(self, time_s: float, *, targets: np.ndarray | None = None,
                     extra_anchors: np.ndarray | None = None) -> None:
        """Kalman update of each track's velocity with the median velocity of its neighbours.

        Neighbours are confirmed tracks seen in the last ``swarm_fresh_frames`` frames within
        ``swarm_radius_m`` (positions predicted to ``time_s``); at least ``swarm_min_neighbours``
        of them are needed. The measurement noise ``swarm_velocity_noise_mps`` is how far a drone's
        velocity may differ from its neighbours' (formation transitions: ~0.5 m/s typical).
        """
        cfg = self.config
        if targets is None:
            self._q = np.full(len(self._ids), cfg.process_noise)
        if cfg.swarm_radius_m <= 0 or self.model.order < 2 or len(self._ids) < 2:
            return
        is_anchor = self._confirmed & (self._misses <= cfg.swarm_fresh_frames) & (self._hits >= cfg.confirm_hits + 1)
        if extra_anchors is not None:  # updated earlier in this frame
            is_anchor[extra_anchors] |= self._confirmed[extra_anchors]
        anchor = np.flatnonzero(is_anchor)
        if len(anchor) < cfg.swarm_min_neighbours:
            return
        subject = np.arange(len(self._ids)) if targets is None else np.asarray(targets, np.int64)
        pos = self.model.propagate(self._x, time_s - self._t)[:, 0]
        k = min(_SWARM_NEIGHBOURS + 1, len(anchor))
        dist, idx = cKDTree(pos[anchor]).query(pos[subject], k=k, distance_upper_bound=cfg.swarm_radius_m,
                                                 workers=query_workers(len(subject)))
        dist, idx = dist.reshape(len(subject), k), idx.reshape(len(subject), k)
        ok = np.isfinite(dist)
        safe = np.where(ok, idx, 0)
        ok &= anchor[safe] != subject[:, None]  # not itself
        ready = ok.sum(axis=1) >= cfg.swarm_min_neighbours
        use = subject[ready]
        if len(use) == 0:
            return
        v_nb = _masked_median(self._x[anchor[safe[ready]], 1], ok[ready])
        if cfg.swarm_calm_speed_mps > 0:
            # a holding swarm is calm: less process noise where the neighbours barely move
            ratio = np.linalg.norm(v_nb, axis=1) / cfg.swarm_calm_speed_mps
            self._q[use] = cfg.process_noise * np.clip(ratio, cfg.swarm_calm_noise_ratio, 1.0)
        P = self._P[use]
        s = P[:, 1, 1] + cfg.swarm_velocity_noise_mps**2
        gain = P[:, :, 1] / s[:, None]
        self._x[use] += gain[:, :, None] * (v_nb - self._x[use, 1])[:, None, :]
        self._P[use] = P - gain[:, :, None] * P[:, None, 1, :]

    def _assign(self, rows, cols, cost, det_count):
        """Optimal assignment of the gated pairs; with ``cascade_frames`` in two rounds.

        The cascade first pairs tracks seen within the last ``cascade_frames`` frames (precise
        predictions), then the longer-coasting ones with the detections left: a track unseen for
        a second cannot take a detection that a freshly seen neighbour explains.
        """
        threshold = self._pair_threshold()
        count = len(self._ids)
        if self.config.cascade_frames <= 0:
            return assign_components(rows, cols, cost, count, det_count, threshold=threshold)
        fresh = self._misses[rows] < self.config.cascade_frames
        t1, d1 = assign_components(rows[fresh], cols[fresh], cost[fresh], count, det_count, threshold=threshold)
        left = ~fresh & ~np.isin(cols, d1)
        t2, d2 = assign_components(rows[left], cols[left], cost[left], count, det_count, threshold=threshold)
        track_idx, det_idx = np.concatenate([t1, t2]), np.concatenate([d1, d2])
        order = np.argsort(track_idx, kind="stable")
        return track_idx[order], det_idx[order]

    def _refreshed_cascade(self, detections, time_s, rows, cols, x_e, P_e, innov, cost):
        """The cascade with a fresh swarm prior between its rounds.

        Round 1 pairs and updates the recently seen tracks; the long-coasting ones then take
        their neighbours' velocities again, now including this frame's updates, and are gated
        anew against the detections left (their predictions moved with the swarm).
        """
        cfg, det_t, threshold = self.config, detections.time_s, self._pair_threshold()
        count, det_count = len(self._ids), len(detections)
        fresh = self._misses[rows] < cfg.cascade_frames
        t1, d1 = assign_components(rows[fresh], cols[fresh], cost[fresh], count, det_count, threshold=threshold)
        edge = self._edge_lookup(rows, cols, t1, d1)
        self._correct(t1, x_e[edge], P_e[edge], innov[edge], det_t[d1])
        stale = np.flatnonzero(self._misses >= cfg.cascade_frames)
        t2, d2 = np.zeros(0, np.int64), np.zeros(0, np.int64)
        if len(stale):
            self._swarm_prior(time_s, targets=stale, extra_anchors=t1)
        if len(stale) and len(d1) < det_count:
            r2, c2, x2, P2, i2, k2 = self._gate(detections, stale)
            keep = ~np.isin(c2, d1)
            r2, c2, x2, P2, i2, k2 = r2[keep], c2[keep], x2[keep], P2[keep], i2[keep], k2[keep]
            if len(r2):
                t2, d2 = assign_components(r2, c2, k2, count, det_count, threshold=threshold)
                edge = self._edge_lookup(r2, c2, t2, d2)
                self._correct(t2, x2[edge], P2[edge], i2[edge], det_t[d2])
        track_idx, det_idx = np.concatenate([t1, t2]), np.concatenate([d1, d2])
        order = np.argsort(track_idx, kind="stable")
        return track_idx[order], det_idx[order]

    def _pair_threshold(self) -> float:
        """Cost above which leaving a track and a detection unpaired is better than pairing them.

        At the gate of a settled track (innovation variance about twice the measurement noise's):
        any gated pair is worth making on its own, but a chain of near-gate pairs does not beat a
        single miss.
        """
        cfg = self.config
        if cfg.new_track_cost > 0:
            # set explicitly: a broad (long-coasting) track may still pair while its
            # 3·ln(s) stays below it (the default caps s near gate_sigma² · 2σ² / e^…)
            return float(cfg.new_track_cost)
        if cfg.cost == "mahalanobis":
            return float(cfg.gate_sigma**2 + 3.0 * np.log(2.0 * cfg.measurement_noise_m**2))
        return float(cfg.gate_m**2)

    @staticmethod
    def _edge_lookup(rows, cols, track_idx, det_idx) -> np.ndarray:
        """Index of each matched (track, detection) pair among the gated edges."""
        key = rows * (cols.max() + 1) + cols
        order = np.argsort(key)
        return order[np.searchsorted(key[order], track_idx * (cols.max() + 1) + det_idx)]

    def _correct(self, track_idx, x, P, innov, det_t) -> None:
        """Kalman update of the matched tracks (measurement = position, isotropic noise)."""
        s = P[:, 0, 0] + self.config.measurement_noise_m**2
        gain = P[:, :, 0] / s[:, None]  # [M, k]
        self._x[track_idx] = x + gain[:, :, None] * innov[:, None, :]
        self._P[track_idx] = P - gain[:, :, None] * P[:, None, 0, :]
        self._t[track_idx] = det_t

    def _touching(self, detections: Detections, idx: np.ndarray) -> np.ndarray:
        """1 where a detection touches background structure (`background_gap` ≤ clutter_contact_m)."""
        return (detections.background_gap_m[idx] <= self.config.clutter_contact_m).astype(np.int64)

    def _judge_clutter(self, detections: Detections, track_idx: np.ndarray, det_idx: np.ndarray) -> None:
        """Updates each hit track's detected box and contact count, then labels the static tracks
        that stand on background structure clutter (never a drone again)."""
        if self.config.clutter_contact_m <= 0 or len(track_idx) == 0:
            return
        pos = detections.position[det_idx]
        self._lo[track_idx] = np.minimum(self._lo[track_idx], pos)
        self._hi[track_idx] = np.maximum(self._hi[track_idx], pos)
        self._size[track_idx] = np.maximum(self._size[track_idx], detections.size[det_idx])
        self._touch[track_idx] += self._touching(detections, det_idx)
        open_ = track_idx[~self._clutter[track_idx]]
        found = open_[self._judge.is_clutter(self._lo[open_], self._hi[open_], self._size[open_], self._first_t[open_],
                                             self._t[open_], self._hits[open_], self._touch[open_])]
        if len(found):
            self._judge.remember((self._lo[found] + self._hi[found]) / 2.0)
            self._clutter[found] = True

    def _keep(self, keep: np.ndarray) -> None:
        if keep.all():
            return
        for name in ("_ids", "_x", "_P", "_t", "_q", "_hits", "_misses", "_age", "_confirmed", "_votes", "_points",
                     "_meas", "_meas_t", "_lo", "_hi", "_size", "_first_t", "_touch", "_clutter"):
            setattr(self, name, getattr(self, name)[keep])

    def _birth(self, detections: Detections, free: np.ndarray) -> None:
        count = len(free)
        if count == 0:
            return
        cfg, k = self.config, self.model.order
        x = np.zeros((count, k, 3))
        x[:, 0] = detections.position[free]
        P0 = np.zeros((count, k, k))
        spread = [cfg.measurement_noise_m, cfg.birth_speed_mps, cfg.birth_speed_mps * 10.0][:k]
        P0[:, np.arange(k), np.arange(k)] = np.square(spread)
        votes = np.zeros((count, len(LABELS)))
        votes[np.arange(count), _label_codes(detections.label[free])] = _weights(detections.score[free])
        ids = np.arange(self._next_id, self._next_id + count)
        self._next_id += count
        ones = np.ones(count, np.int64)
        self._ids = np.concatenate([self._ids, ids])
        self._x = np.concatenate([self._x, x])
        self._P = np.concatenate([self._P, P0])
        self._t = np.concatenate([self._t, detections.time_s[free]])
        self._q = np.concatenate([self._q, np.full(count, cfg.process_noise)])
        self._hits = np.concatenate([self._hits, ones])
        self._misses = np.concatenate([self._misses, 0 * ones])
        self._age = np.concatenate([self._age, ones])
        self._confirmed = np.concatenate([self._confirmed, ones >= self.config.confirm_hits])
        self._votes = np.concatenate([self._votes, votes])
        self._points = np.concatenate([self._points, detections.points[free]])
        self._meas = np.concatenate([self._meas, detections.position[free]])
        self._meas_t = np.concatenate([self._meas_t, detections.time_s[free]])
        self._lo = np.concatenate([self._lo, detections.position[free]])
        self._hi = np.concatenate([self._hi, detections.position[free]])
        self._size = np.concatenate([self._size, detections.size[free]])
        self._first_t = np.concatenate([self._first_t, detections.time_s[free]])
        self._touch = np.concatenate([self._touch, self._touching(detections, free)])
        self._clutter = np.concatenate([self._clutter, np.zeros(count, bool)])

    def _report(self, time_s: float) -> TrackFrame:
        """The live tracks predicted to the frame time."""
        k = self.model.order
        # a detection measured after the frame start is predicted back to it (the mean needs no
        # covariance, so a negative step is fine here)
        x = self.model.propagate(self._x, time_s - self._t)
        # the position variance the frame time's prediction carries (a coasting track's grows
        # with its process noise); a detection after the frame start is not shrunk back
        _, P = self.model.predict(self._x[:, :, :1], self._P, np.maximum(time_s - self._t, 0.0), self._q)
        state = np.where(self._confirmed, np.where(self._misses == 0, 1, 2), 0).astype(np.int8)
        votes = self._votes
        decided = votes[:, :2].sum(axis=1)
        winner = np.where(decided > 0, np.argmax(votes[:, :2], axis=1), 2)
        total = np.where(decided > 0, decided, votes.sum(axis=1))
        share = np.divide(votes[np.arange(len(votes)), winner], total, out=np.zeros(len(votes)), where=total > 0)
        # judged static structure: clutter whatever the classifier voted (its score: that vote's share)
        winner = np.where(self._clutter, CLUTTER, winner)
        count = len(self._ids)
        return TrackFrame(
            time_s=time_s,
            frame=self.frame,
            track_id=self._ids.copy(),
            state=state,
            position=x[:, 0].copy(),
            velocity=x[:, 1].copy() if k > 1 else np.zeros((count, 3)),
            label=winner.astype(np.int8),
            score=share,
            points=self._points.copy(),
            hits=self._hits.copy(),
            misses=self._misses.copy(),
            age=self._age.copy(),
            measurement=self._meas.copy(),  # the raw detection of this frame (NaN: missed)
            measurement_time=self._meas_t.copy(),
            position_sigma=np.sqrt(P[:, 0, 0]),
            last_measurement_s=self._t.copy(),
        )


def _check(config: TrackConfig) -> None:
    """One-line errors for settings the tracker cannot run with."""
    for name in ("gate_m", "measurement_noise_m", "gate_sigma"):
        if not getattr(config, name) > 0:
            raise InputError(f"track.{name}: must be > 0, got {getattr(config, name)!r}")
    if config.confirm_hits < 1 or config.max_missed_frames < 0 or config.tentative_max_missed < 0:
        raise InputError("track: confirm_hits must be >= 1 and max_missed_frames, tentative_max_missed >= 0")
    if config.swarm_radius_m > 0 and not (config.swarm_velocity_noise_mps > 0 and config.swarm_min_neighbours >= 1
                                          and config.swarm_fresh_frames >= 0):
        raise InputError("track: swarm_velocity_noise_mps must be > 0, swarm_min_neighbours >= 1, "
                         "swarm_fresh_frames >= 0")
    if not 0 < config.swarm_calm_noise_ratio <= 1:
        raise InputError(f"track.swarm_calm_noise_ratio: must be in (0, 1], got {config.swarm_calm_noise_ratio!r}")
    if config.cascade_frames < 0 or config.new_track_cost < 0:
        raise InputError("track: cascade_frames and new_track_cost must be >= 0")


def _pairs_within(points: np.ndarray, centres: np.ndarray, radius: np.ndarray):
    """Every (centre i, point j) with |points[j] - centres[i]| < radius[i], sorted by (i, j).

    A k-d tree over the points answers two nearest-neighbour queries (the centres of the 95 %
    smallest radii with their largest radius, the rest with theirs); the centres with
    `_NEIGHBOURS` points inside get all of theirs from a ball query.
    """
    if len(centres) == 0 or len(points) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    tree = cKDTree(points, balanced_tree=False, compact_nodes=False)  # built every frame: build fast
    k = min(_NEIGHBOURS, len(points))
    cut = np.partition(radius, (len(radius) - 1) * 95 // 100)[(len(radius) - 1) * 95 // 100]
    rows, cols, full = [], [], []
    for sel in (np.flatnonzero(radius <= cut), np.flatnonzero(radius > cut)):
        if len(sel) == 0:
            continue
        dist, idx = tree.query(centres[sel], k=k, distance_upper_bound=float(radius[sel].max()),
                               workers=query_workers(len(sel)))
        ok = dist.reshape(len(sel), k) < radius[sel, None]
        whole = ok[:, -1] if k < len(points) else np.zeros(len(sel), bool)
        full.append(sel[whole])
        ok[whole] = False
        rows.append(np.repeat(sel, k)[ok.ravel()])
        cols.append(idx.reshape(len(sel), k)[ok])
    full = np.concatenate(full)
    if len(full):  # more points inside than looked up: take them all
        lists = tree.query_ball_point(centres[full], radius[full], workers=query_workers(len(full)))
        rows.append(np.repeat(full, [len(item) for item in lists]))
        cols.append(np.concatenate([np.asarray(item, np.int64) for item in lists]))
    rows, cols = np.concatenate(rows), np.concatenate(cols).astype(np.int64)
    order = np.argsort(rows * len(points) + cols, kind="stable")
    return rows[order], cols[order]


def query_workers(count: int) -> int:
    """Threads for a k-d tree query of ``count`` points: all cores for big ones (a 15,000-track
    frame), one for small ones (starting threads costs more than they save)."""
    return -1 if count >= _PARALLEL_QUERIES else 1


_SORTED_LABELS = np.asarray(sorted(LABELS))
_SORTED_TO_CODE = np.array([LABELS.index(name) for name in sorted(LABELS)])


def _masked_median(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Median over axis 1 of values [U, k, 3] where valid [U, k] (every row has a valid entry).

    np.nanmedian goes through masked arrays and is ~10x slower on these small rows.
    """
    filled = np.where(valid[:, :, None], values, np.inf)
    filled.sort(axis=1)
    n = valid.sum(axis=1)
    lo, hi = ((n - 1) // 2)[:, None, None], (n // 2)[:, None, None]
    return 0.5 * (np.take_along_axis(filled, np.broadcast_to(lo, (len(n), 1, 3)), 1)
                  + np.take_along_axis(filled, np.broadcast_to(hi, (len(n), 1, 3)), 1))[:, 0]


def _label_codes(labels: np.ndarray) -> np.ndarray:
    """Vote column of each class name (labels are validated by `Detections`)."""
    return _SORTED_TO_CODE[np.searchsorted(_SORTED_LABELS, labels)]


def _weights(score: np.ndarray) -> np.ndarray:
    # a missing score (NaN) still counts as one plain vote
    return np.where(np.isfinite(score), np.clip(score, 0.0, 1.0), 1.0)
