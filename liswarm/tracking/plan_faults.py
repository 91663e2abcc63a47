"""Fault tests against a show plan (see liswarm/tracking/faults.py): detections read against
the planned slots of each drone."""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from liswarm.tracking.fault_events import (
    _ONSET_STEP_S, _RUN, _SIGHTINGS_S, FAULT_KINDS, G, FaultEvent, quiet_nan_warnings,
)

if TYPE_CHECKING:
    from liswarm.tracking.faults import FaultDetector

__all__ = ["PlanSlots"]


class PlanSlots:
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
        with np.errstate(all="ignore"), quiet_nan_warnings():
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
            o._raised[kind][o.row_of(track_id)] = True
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
