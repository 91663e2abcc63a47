"""Fault tests against a show plan: detections read against the planned slots of each drone.

See liswarm/tracking/faults.py for what each kind means here; the slots live in
liswarm/tracking/plan_slots.py, the fits in liswarm/tracking/plan_fits.py.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from liswarm.constants import G
from liswarm.errors import InputError
from liswarm.tracking.fault_detector import FAULT_KINDS, FaultDetector, FaultEvent, shadowed
from liswarm.tracking.history import TrackColumns, TrackHistory
from liswarm.tracking.plan_fits import FaultFit, PartFit, SlotFits
from liswarm.tracking.plan_slots import PlanSlots
from liswarm.tracking.track_frame import NOT_DRONE, TrackFrame

__all__ = ["PlanFaultDetector"]

_RUN = 8  # newest off-plan detections of a tied track that its fits weigh
_SIGHTINGS_S = 30.0  # detections kept to tell whether a silent slot's line of sight is open


@dataclass
class _OffPlan:
    """A buffered detection off every slot."""

    t: float  # [s]
    position: np.ndarray  # [m], [3]
    track_id: int
    explained: bool  # by a fault already reported: no evidence of another
    bird: bool


@dataclass
class _Faulty:
    """A drone reported faulty, followed so that its later detections raise nothing more."""

    seen_t: float  # last sighting [s]
    position: np.ndarray  # … where [m]
    slot: int
    onset_s: float  # fall onset [s] (NaN: no fall)
    drift_mps: np.ndarray  # fitted drift velocity [m/s] (zero: none)


@dataclass(frozen=True)
class _Candidate:
    """A slot whose fault explains buffered detections ``selection`` (``fit.used`` of them)."""

    count: int
    slot: int
    fit: FaultFit | PartFit
    selection: np.ndarray


class _Sorted(NamedTuple):
    """This frame's detections (rows ``idx`` of the frame) sorted against the slots."""

    m: np.ndarray  # positions [n, 3]
    mt: np.ndarray  # times [n]
    r: np.ndarray  # history rows [n]
    tie: np.ndarray  # slot each track is tied to (-1: none)
    on_own: np.ndarray  # on its tied slot
    near_other: np.ndarray  # near another slot (an identity question)
    clear: np.ndarray  # off every slot
    n_other: np.ndarray  # nearest other slot
    seen_slot: np.ndarray  # slot seen by it (-1: none)


class PlanFaultDetector(FaultDetector):
    """Fault events from detections read against a show plan.

    Args:
        plan: the show plan, ``plan.positions(t_s) -> [drones, 3]`` [m].
        **settings: `liswarm.config.FaultConfig` fields by name (see `FaultDetector`).
    """

    def __init__(self, plan, **settings):
        if not callable(getattr(plan, "positions", None)):
            raise InputError(f"faults: plan must have positions(t_s) -> [drones, 3], got {type(plan).__name__}")
        super().__init__(**settings)
        cfg = self.config
        self.plan = plan
        self.history = TrackHistory(kinds=FAULT_KINDS)  # rows only: the fits read detections
        self.ties = self.history.attach(TrackColumns(
            tie=(np.int64(-1), ()),  # the planned drone a track follows (-1: none)
            cand=(np.int64(-1), ()),  # a slot it keeps landing on …
            cand_n=(np.int64(0), ()),  # … how many detections in a row …
            cand_t=(np.nan, ()),  # … since [s]
            stray=(False, ()),  # seen off every slot while untied
            run_t=(np.nan, (_RUN,)),  # detections off every slot since last on its own [s] …
            run_p=(np.nan, (_RUN, 3)),  # … [m] (a ring: the newest _RUN of them) …
            run_n=(np.int64(0), ()),  # … and how many were written since
        ))
        # the fits read a slot back to two evidence windows (onsets before the oldest evidence)
        self.slots = PlanSlots(plan, horizon_s=2.0 * cfg.evidence_window_s + 1.0)
        self.fits = SlotFits(self.slots, cfg)
        self.gate = self.fits.gate
        self.dt = 0.1  # frame period [s], measured from the frame times
        self._last_t = None
        self.orphans: deque[_OffPlan] = deque()
        self.faulty: list[_Faulty] = []
        self.sightings: deque = deque()  # per frame: (t, directions [n, 3], ranges [n], slot seen or -1)

    def _check(self, tracks: TrackFrame) -> list[FaultEvent]:
        t, cfg, history = tracks.time_s, self.config, self.history
        gone = history.gone(tracks)
        rows, _ = history.assign(tracks)
        history.record(tracks, rows)
        P, V = self.slots.advance(t)
        if self._last_t is not None and t > self._last_t:
            self.dt = 0.9 * self.dt + 0.1 * min(t - self._last_t, 1.0) if history.frames > 2 else t - self._last_t
        self._last_t = t
        while self.orphans and self.orphans[0].t < t - cfg.evidence_window_s:
            self.orphans.popleft()
        idx = np.flatnonzero((tracks.misses == 0) & np.isfinite(tracks.measurement[:, 0]))
        events: list[FaultEvent] = []
        while self.sightings and self.sightings[0][0] < t - _SIGHTINGS_S:
            self.sightings.popleft()
        if len(idx):
            d = self._sort(tracks, rows, t, idx, P, V)
            self._note_slots(t, d)
            self._update_ties(tracks, idx, d)
            events += self._off_plan(tracks, t, idx, P, d)
        if cfg.vanish_frames > 0:
            events += self._vanish(tracks, t, P)
        history.end_frame(tracks, rows, gone)
        return events

    # ------------------------------------------------------------ read-only
    def tied_slots(self, track_ids) -> np.ndarray:
        """The planned drone (plan row) each track of the last checked frame is tied to, int [n] (-1: none)."""
        h, ids = self.history, np.asarray(track_ids, np.int64).reshape(-1)
        if not len(h._ids):
            return np.full(len(ids), -1, np.int64)
        where = np.minimum(np.searchsorted(h._ids, ids), len(h._ids) - 1)
        return np.where(h._ids[where] == ids, self.ties.tie[h._id_rows[where]], -1)

    def faulty_slots(self) -> np.ndarray:
        """Whether a fault was reported for each planned drone so far, bool [drones] (a copy)."""
        return self.slots.done.copy() if self.slots.count else np.zeros(0, bool)

    # --------------------------------------------------------------- per frame
    def _sort(self, tracks: TrackFrame, rows, t, idx, P, V) -> _Sorted:
        """Sorts detections into on their own slot / near another slot / off every slot."""
        cfg, gate = self.config, self.gate
        m = tracks.measurement[idx].astype(np.float64)
        mt = tracks.measurement_time[idx]
        mt = np.where(np.isfinite(mt), mt, t)
        k = min(4, self.slots.count)
        near = cKDTree(P).query(m, k=k)[1].reshape(len(idx), k)
        # exact distances at the detection time (the plan moves up to a few m/s within a frame)
        dist = np.linalg.norm(P[near] + V[near] * (mt - t)[:, None, None] - m[:, None, :], axis=2)
        r = rows[idx]
        tie = self.ties.tie[r]
        tied = tie >= 0
        slot = np.maximum(tie, 0)
        own = np.where(tied, np.linalg.norm(P[slot] + V[slot] * (mt - t)[:, None] - m, axis=1), np.inf)
        other = np.where(near == tie[:, None], np.inf, dist)
        best = np.argmin(other, axis=1)
        n_other, d_other = near[np.arange(len(idx)), best], other[np.arange(len(idx)), best]
        on_own = own <= gate
        # a tied track landing near another slot: an identity question, no evidence (drift_reclaim_m
        # 0: it is evidence); an untied one landing on a slot: a tie candidate
        near_other = ~on_own & np.where(tied, d_other <= cfg.drift_reclaim_m, d_other <= gate)
        clear = ~on_own & ~near_other & np.where(tied, True, d_other > max(gate, cfg.drift_reclaim_m))
        seen_slot = np.where(on_own, tie, np.where(d_other <= gate, n_other, -1))
        return _Sorted(m, mt, r, tie, on_own, near_other, clear, n_other, seen_slot)

    def _note_slots(self, t, d: _Sorted) -> None:
        """Slots seen this frame (by any track), and every detection's direction for `_in_sight`."""
        rng = np.linalg.norm(d.m, axis=1)
        self.sightings.append((t, d.m / np.maximum(rng, 1e-9)[:, None], rng, d.seen_slot))
        self.slots.note(t, d.seen_slot, d.mt, d.m)

    def _update_ties(self, tracks: TrackFrame, idx, d: _Sorted) -> None:
        """On its own slot a track's run restarts; landing on one other slot again and again
        (for plan_tie_s) ties it there; seen off every slot while untied, it never ties."""
        cfg, ties = self.config, self.ties
        r, tie, n_other, mt = d.r, d.tie, d.n_other, d.mt
        ties.run_n[r[d.on_own]] = 0
        ties.cand_n[r[d.on_own]] = 0
        hop = np.flatnonzero(d.near_other)
        if len(hop):
            rh = r[hop]
            same = (ties.cand[rh] == n_other[hop]) & (ties.cand_n[rh] > 0)
            ties.cand_n[rh] = np.where(same, ties.cand_n[rh] + 1, 1)
            ties.cand_t[rh] = np.where(same, ties.cand_t[rh], mt[hop])
            ties.cand[rh] = n_other[hop]
            # a drone passing another's slot stays on it only briefly
            ready = (ties.cand_n[rh] >= cfg.plan_tie_hits) & (mt[hop] - ties.cand_t[rh] >= cfg.plan_tie_s - 1e-6)
            now = hop[ready & ~ties.stray[rh]]
            ties.tie[r[now]] = n_other[now]
            ties.run_n[r[now]] = 0
            ties.cand_n[r[now]] = 0
            self.slots.track[n_other[now]] = tracks.track_id[idx[now]]
        ties.cand_n[r[d.clear]] = 0
        # a track seen off every slot before it was tied follows no planned drone (a bird, a part,
        # a faulty drone): it cannot pass for a drone leaving its slot
        ties.stray[r[d.clear & (tie < 0)]] = True
        live = np.flatnonzero(d.on_own)
        self.slots.track[tie[live]] = tracks.track_id[idx[live]]

    def _off_plan(self, tracks: TrackFrame, t, idx, P, d: _Sorted) -> list[FaultEvent]:
        """Detections off every slot: buffered (unless a drone reported faulty explains them),
        added to their tied track's run, and tried as faults."""
        ties, reported = self.ties, self.history.rows.reported
        off = np.flatnonzero(d.clear)
        if len(off) == 0:
            return []
        m, mt, r, tie = d.m, d.mt, d.r, d.tie
        explained = np.zeros(len(off), bool)
        for n, i in enumerate(off.tolist()):
            explained[n] = reported[r[i]].any() or self._of_faulty(float(mt[i]), m[i])
            self.orphans.append(_OffPlan(float(mt[i]), m[i].copy(), int(tracks.track_id[idx[i]]),
                                         bool(explained[n]), tracks.label[idx[i]] in NOT_DRONE))
        events: list[FaultEvent] = []
        tied = off[(tie[off] >= 0) & ~explained]
        if len(tied):
            col = ties.run_n[r[tied]] % _RUN
            ties.run_t[r[tied], col] = mt[tied]
            ties.run_p[r[tied], col] = m[tied]
            ties.run_n[r[tied]] += 1
            for i in tied.tolist():
                events += self._tied_checks(tracks, idx[i], r[i], int(tie[i]), t)
        return events + self._orphan_checks(tracks, t, P, m[off], mt[off], idx[off])

    def _of_faulty(self, t: float, q: np.ndarray) -> bool:
        """Whether a detection off every slot can be a drone already reported faulty, and follows
        it if so. Since its last sighting a frozen drone stayed put, a drifting one kept drifting
        off its slot at the fitted velocity (a drone that lost a rotor is carried along with its
        slot), each within the gate plus 1 m/s of it; a fallen one also fell (at most at g) and is
        let go twice the evidence window after its last sighting."""
        cfg, gate = self.config, self.gate
        window = cfg.evidence_window_s
        self.faulty = [f for f in self.faulty if not (np.isfinite(f.onset_s) and t - f.seen_t > 2.0 * window)]
        for f in self.faulty:
            dt = max(t - f.seen_t, 0.0)
            if np.isfinite(f.onset_s):  # fallen at onset: at most a free fall deeper since
                reach = gate + cfg.drift_max_speed_mps * min(dt, 1.0)
                down = f.position[2] - q[2]
                deeper = 0.5 * G * ((t - f.onset_s) ** 2 - (f.seen_t - f.onset_s) ** 2)
                ok = np.linalg.norm((q - f.position)[:2]) <= reach and -gate <= down <= deeper + reach
            else:  # stayed put (frozen), or carried along with its slot while drifting off it
                reach = gate + 1.0 * min(dt, window)
                moved = self.slots.at(f.slot, t) - self.slots.at(f.slot, f.seen_t)
                ok = min(np.linalg.norm(q - f.position), np.linalg.norm(q - f.position - moved - f.drift_mps * dt)) \
                    <= reach
            if ok:
                f.seen_t, f.position = t, q.copy()
                return True
        return False

    # -------------------------------------------------------- one tied track
    def _run(self, row: int, t: float):
        """The track's detections off every slot since it was last on its own (within the
        evidence window), by time."""
        written = int(self.ties.run_n[row])
        cols = np.arange(written - min(written, _RUN), written) % _RUN  # this run's, oldest first
        T, Q = self.ties.run_t[row, cols], self.ties.run_p[row, cols]
        order = np.argsort(T, kind="stable")
        keep = order[T[order] >= t - self.config.evidence_window_s]
        return T[keep], Q[keep]

    def _tied_checks(self, tracks: TrackFrame, i, row, slot, t) -> list[FaultEvent]:
        """A tied track's run of detections off its slot, fitted to a fall, a freeze, a drift."""
        cfg, slots = self.config, self.slots
        if slots.done[slot] or self.history.rows.reported[row].any():
            return []
        T, Q = self._run(row, t)
        if len(T) == 0 or slots.last_on[slot] > T[0] + 1e-6:  # its drone was seen on the slot since
            return []
        for fit in (self.fits.fall, self.fits.freeze, self.fits.drift):  # fewest free parameters first
            found = fit(slot, T, Q)
            if found is not None:
                return self._report(found.kind, tracks, i, slot, t, f"{found.detail} (plan drone {slot})",
                                    onset=found.onset_s, drift=found.drift_mps)
        off = np.linalg.norm(Q - slots.planned(slot, T)[0], axis=1)
        k = cfg.sustain_frames
        if len(T) >= k and (off[-k:] >= cfg.drift_m).all():
            return self._report("drift", tracks, i, slot, t, f"{off[-1]:.2f} m off its slot (plan drone {slot})")
        return []

    # ------------------------------------------------------------- orphans
    def _orphan_checks(self, tracks: TrackFrame, t, P, m, mt, idx) -> list[FaultEvent]:
        """Each new detection off every slot (with the buffered ones) tried as the fall of a slot
        above it silent since, else a part falling off a drone still seen, else a steady drift of
        a slot silent since: the candidate explaining most detections is reported."""
        if len(self.orphans) < 2:
            return []
        buf = {"t": np.array([o.t for o in self.orphans]), "p": np.stack([o.position for o in self.orphans]),
               "id": np.array([o.track_id for o in self.orphans]),
               "used": np.array([o.explained for o in self.orphans]),
               "bird": np.array([o.bird for o in self.orphans])}
        buf["static"] = self._static(buf["t"], buf["p"])
        tree2 = cKDTree(P[:, :2])
        events: list[FaultEvent] = []
        for q, tq, i in zip(m, mt, idx.tolist()):
            newest = np.flatnonzero((buf["t"] == tq) & (buf["id"] == tracks.track_id[i]))
            if len(newest) == 0 or buf["used"][newest[-1]] or buf["static"][newest[-1]]:
                continue
            falls, parts = self._falling_candidates(newest[-1], buf, P, tree2)
            free = ~buf["used"] & ~buf["static"]
            drifts = [] if falls or parts else self._orphan_drifts(buf["t"], buf["p"], free, newest[-1], P)
            events += self._orphan_report(tracks, t, i, q, buf["used"], falls, parts, drifts)
        return events

    def _falling_candidates(self, k, buf, P, tree2) -> tuple[list[_Candidate], list[_Candidate]]:
        """Slots above detection ``k`` whose drone may have fallen, or lost a part that falls."""
        cfg, slots = self.config, self.slots
        q = buf["p"][k]
        reach = 1.0 + cfg.split_radius_m + cfg.fall_tolerance_mps * cfg.evidence_window_s
        falls, parts = [], []
        for slot in tree2.query_ball_point(q[:2], reach):
            if P[slot, 2] < q[2] + 0.5 * self.gate:
                continue
            sel = self._below(slot, buf["t"], buf["p"], ~buf["used"] & ~buf["static"], k)
            if sel is None:
                continue
            after = sel[buf["t"][sel] > slots.last_on[slot] - 1e-6]  # a falling drone is not seen on its slot since
            if len(after) >= cfg.fall_detections and after[-1] == k:
                found = self.fits.fall(slot, buf["t"][after], buf["p"][after], subset=True)
                if found is not None:
                    falls.append(_Candidate(found.count, slot, found, after))
                    continue
            sel = sel[~buf["bird"][sel]]  # birds below a show are what a falling part is told from
            if not falls and len(sel) >= 2 and sel[-1] == k:
                part = self.fits.part(slot, buf["t"][sel], buf["p"][sel])
                if part is not None and slots.last_on[slot] > part.first_s + 1e-6:  # the drone seen after its part
                    parts.append(_Candidate(part.count, slot, part, sel))
        return falls, parts

    def _orphan_report(self, tracks: TrackFrame, t, i, q, used, falls, parts, drifts) -> list[FaultEvent]:
        """The event of the best candidate (a fall before a part before a drift); its detections
        are explained from now on."""
        slots = self.slots
        if falls:
            best = max(falls, key=lambda c: c.count)
            self._mark(best.selection[best.fit.used], used)
            if slots.done[best.slot]:
                return []
            return self._report("fall", tracks, self._track_index(tracks, slots.track[best.slot]), best.slot, t,
                                f"{best.fit.detail} (plan drone {best.slot}, its detections in other tracks)",
                                where=q, onset=best.fit.onset_s)
        if parts:
            best = max(parts, key=lambda c: c.count)
            self._mark(best.selection[best.fit.used], used)
            if slots.done[best.slot]:
                return []
            return self._report("split", tracks, i, best.slot, t,
                                f"part of plan drone {best.slot} (track {slots.track[best.slot]}), "
                                f"{best.fit.drop_m:.1f} m below it and falling ({best.fit.count} detections)")
        if drifts:
            # the most detections explained, at the slowest drift: the likeliest drone
            best = max(drifts, key=lambda c: (c.count, -np.linalg.norm(c.fit.drift_mps)))
            self._mark(best.selection[best.fit.used], used)
            return self._report("drift", tracks, self._track_index(tracks, slots.track[best.slot]), best.slot, t,
                                f"{best.fit.detail} (plan drone {best.slot}, its detections in other tracks)",
                                where=q, drift=best.fit.drift_mps)
        return []

    def _orphan_drifts(self, OT, OP, free, k, P) -> list[_Candidate]:
        """Slots silent since before detection ``k`` from which a steady drift reaches it and
        enough other unexplained detections."""
        cfg, slots = self.config, self.slots
        tq, q = OT[k], OP[k]
        vmax, window = cfg.drift_max_speed_mps, cfg.evidence_window_s
        out = []
        for slot in cKDTree(P).query_ball_point(q, self.gate + vmax * window):
            since = slots.last_on[slot]
            if slots.done[slot] or not np.isfinite(since) or tq - since < 0.3:
                continue
            plan_O, _ = slots.planned(slot, OT)
            reach = self.gate + vmax * np.minimum(OT - since, window)
            sel = np.flatnonzero(free & (OT > since) & (OT <= tq) & (np.linalg.norm(OP - plan_O, axis=1) <= reach))
            if k not in sel or len(sel) < cfg.drift_detections:
                continue
            sel = np.r_[sel[sel != k][np.argsort(OT[sel[sel != k]], kind="stable")], k]
            found = self.fits.drift(slot, OT[sel], OP[sel], subset=True)
            if found is not None:
                out.append(_Candidate(found.count, slot, found, sel))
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
        cfg = self.config
        plan_O, _ = self.slots.planned(slot, OT)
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
            self.orphans[j].explained = True

    @staticmethod
    def _track_index(tracks: TrackFrame, track_id: int) -> int:
        hit = np.flatnonzero(tracks.track_id == track_id)
        return int(hit[0]) if len(hit) else -1

    def _report(self, kind, tracks: TrackFrame, i, slot, t, detail, *, where=None, onset=np.nan,
                drift=None) -> list[FaultEvent]:
        """One event for planned drone ``slot`` (reported once); the drone is followed from now on
        (`_of_faulty`) so that its later detections raise nothing more."""
        self.slots.done[slot] = True
        seen = where if where is not None else (tracks.measurement[i] if i >= 0 else None)
        if kind != "vanish" and seen is not None and np.isfinite(seen).all():
            t_seen = float(np.nan_to_num(tracks.measurement_time[i], nan=t)) if where is None else t
            moving = drift is not None and kind != "freeze"
            self.faulty.append(_Faulty(t_seen, np.asarray(seen, np.float64).copy(), slot,
                                       onset if kind == "fall" else np.nan,
                                       np.asarray(drift, np.float64) if moving else np.zeros(3)))
        if i >= 0:
            track_id = int(tracks.track_id[i])
            self.history.reported(kind)[self.history.row_of(track_id)] = True
            for orphan in self.orphans:  # its detections off the plan so far are this fault's
                if orphan.track_id == track_id:
                    orphan.explained = True
        else:
            track_id = int(self.slots.track[slot])
        if where is not None:  # seen in another track: report where that detection is
            pos = where
        elif i >= 0:
            pos = tracks.position[i]
        else:  # the drone's track is gone: report at its last sighting on the slot
            pos = self.slots.last_pos[slot]
        return [FaultEvent(t, track_id, kind, float(pos[0]), float(pos[1]), float(pos[2]), detail)]

    # ------------------------------------------------------------- vanish
    def _vanish(self, tracks: TrackFrame, t, P) -> list[FaultEvent]:
        """Slots seen at their usual rate, now silent improbably long while their neighbours on the
        sensor's image are seen and nothing planned stands in front of them."""
        cfg, slots = self.config, self.slots
        cand = self._silent_slots(tracks, t)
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
            seen = slots.silent[nb] < slots.silent[s]
            if seen.mean() < cfg.vanish_seen_share or not _surrounded(U[s], U[nb[seen]]):
                continue
            if cfg.vanish_shadow_m > 0 and shadowed(P[s][None], P[np.arange(slots.count) != s], cfg.vanish_shadow_m)[0]:
                continue
            if not self._in_sight(s, U[s], rng[s], t - slots.silent[s] * self.dt):
                continue
            events += self._report("vanish", tracks, self._track_index(tracks, slots.track[s]), s, t,
                                   f"plan drone {s} unseen for {slots.silent[s]} frames while "
                                   f"{int(seen.sum())}/{len(nb)} of its neighbours were seen")
        return events

    def _silent_slots(self, tracks: TrackFrame, t) -> np.ndarray:
        """Slots seen at their usual rate, silent improbably long, whose track (if any) is unseen too."""
        cfg, slots = self.config, self.slots
        frames_seen = np.maximum((t - slots.first_on) / max(self.dt, 1e-3) + 1.0 - slots.silent, 1.0)
        cand = np.flatnonzero((slots.silent >= cfg.vanish_frames) & ~slots.done & (slots.track >= 0)
                              & (slots.on_frames >= cfg.vanish_frames) & np.isfinite(slots.first_on))
        if len(cand) == 0:
            return cand
        p = cfg.vanish_miss_probability
        if p > 0:
            rate = np.clip(slots.on_frames[cand] / frames_seen[cand], 1e-6, 1 - 1e-12)
            cand = cand[slots.silent[cand] * np.log1p(-rate) < np.log(p)]
        # its track (if still there) must be unseen too: a track seen off the plan is for the other tests
        ok = []
        for s in cand.tolist():
            j = self._track_index(tracks, slots.track[s])
            if j < 0 or tracks.misses[j] >= cfg.vanish_frames:
                ok.append(s)
        return np.asarray(ok, np.int64)

    def _in_sight(self, slot: int, u: np.ndarray, rng: float, since: float) -> bool:
        """Whether something else at about ``rng`` was detected along direction ``u`` since
        ``since``: the line of sight to there is open (a tree or a pole hides everything behind
        it, and the detector never sees clutter: it is cut before tracking)."""
        radius = 0.5 * self.config.vanish_neighbour_m
        for ts, U, R, S in self.sightings:
            if ts < since or len(R) == 0:
                continue
            close = (np.abs(R - rng) <= self.config.vanish_neighbour_m) & (U @ u >= np.cos(radius / max(rng, 1e-9))) \
                & (S != slot)
            if close.any():
                return True
        return False


def _surrounded(u: np.ndarray, others: np.ndarray) -> bool:
    """Whether directions ``others`` [n, 3] lie on all four sides of ``u`` on the image."""
    side = np.cross(u, [0.0, 0.0, 1.0])
    side /= max(np.linalg.norm(side), 1e-12)
    up = np.cross(side, u)
    d = others - u
    x, y = d @ side, d @ up
    return bool((x > 0).any() and (x < 0).any() and (y > 0).any() and (y < 0).any())
