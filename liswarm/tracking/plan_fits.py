"""Fits of detections off a planned slot to a fault: a fall, a freeze, a drift, a falling part.

Each fit tries one onset τ per step of a grid (`_ONSET_STEP_S`) and returns a `FaultFit` (or a
`PartFit`) for the best onset, or None when no onset explains the detections.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from liswarm.config import FaultConfig
from liswarm.constants import G
from liswarm.tracking.fault_detector import quiet_nan_warnings
from liswarm.tracking.plan_slots import PlanSlots

__all__ = ["FaultFit", "PartFit", "SlotFits"]

_ONSET_STEP_S = 0.02  # grid of fault onsets tried
_PART_TERMINAL_MPS = 2.0  # slowest fall of a part: drag-limited at this speed


@dataclass(frozen=True)
class FaultFit:
    """A fault that explains detections off a slot.

    Attributes:
        kind: "fall" | "freeze" | "drift".
        detail: one line of evidence.
        onset_s: the fitted onset τ [s].
        used: which of the detections fit, [n] bool (None: all of them).
        drift_mps: the fitted drift velocity [m/s], [3] (drift only).
    """

    kind: str
    detail: str
    onset_s: float
    used: np.ndarray | None = None
    drift_mps: np.ndarray | None = None

    @property
    def count(self) -> int:
        """Detections explained (with ``used``)."""
        return int(self.used.sum())


@dataclass(frozen=True)
class PartFit:
    """A part falling off a slot's drone.

    Attributes:
        count: detections that fit.
        drop_m: how far the newest is below the slot [m].
        first_s: first detection of the part [s].
        used: which of the detections fit, [n] bool.
    """

    count: int
    drop_m: float
    first_s: float
    used: np.ndarray


class SlotFits:
    """The fits, against the slots of ``slots`` with the thresholds of ``config``."""

    def __init__(self, slots: PlanSlots, config: FaultConfig):
        self.slots, self.cfg = slots, config
        self.gate = config.plan_gate_sigma * config.noise_m

    def _onsets(self, slot: int, first: float) -> np.ndarray:
        return self.slots.onsets(slot, first, window_s=self.cfg.evidence_window_s, step_s=_ONSET_STEP_S)

    def fall(self, slot, T, Q, *, subset: bool = False) -> FaultFit | None:
        """Detections (T [n] [s], Q [n, 3] [m]) off the slot where its planned state at one onset τ,
        falling at g, puts them; ``subset``: the newest and enough others (detections of unrelated
        objects mixed in), else all."""
        cfg, gate = self.cfg, self.gate
        taus = self._onsets(slot, T[0])
        if len(T) < cfg.fall_detections or len(taus) == 0:
            return None
        ev = self.slots.evidence(slot, T, Q)
        T, Q, plan_T, pre = ev.t, ev.q, ev.planned, ev.pre
        p_tau, v_tau = self.slots.planned(slot, taus)  # [k, 3]
        dt = T[None, :] - taus[:, None]  # [k, n]
        after = dt > 0
        fallen = p_tau[:, None, :] + v_tau[:, None, :] * dt[..., None]
        fallen[..., 2] -= 0.5 * G * dt**2
        pred = np.where(after[..., None], fallen, plan_T[None])
        dz = np.abs(Q[None, :, 2] - pred[..., 2])
        dxy = np.linalg.norm(Q[None, :, :2] - pred[..., :2], axis=2)
        # height: free fall is exact for the second or two a fall is in view; across: the drone's
        # own velocity is known only roughly
        fit = (dz <= 0.5 * gate) & (dxy <= gate + cfg.fall_tolerance_mps * np.maximum(dt, 0.0))
        fits = fit[:, pre:]
        if subset:
            span = np.array([np.ptp(T[pre:][f]) if f.any() else 0.0 for f in fits])
            ok = (fits.sum(1) >= cfg.fall_detections) & fits[:, -1] & (span >= 0.05) & fit[:, :pre].all(1)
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
        ok &= (0.5 * G * dt[:, -1] ** 2 >= gate) & (drop >= gate) & (np.nan_to_num(descent) >= gate)
        if not ok.any():
            return None
        j = np.flatnonzero(ok)[np.argmax(fits[ok].sum(1))]
        return FaultFit("fall", f"fell {drop:.1f} m below its slot in {dt[j, -1]:.2f} s "
                        f"({int(fits[j].sum())} detections fit g)", float(taus[j]), fits[j])

    def freeze(self, slot, T, Q) -> FaultFit | None:
        """All detections where the slot was at one onset τ, while the slot moved freeze_lag_m on."""
        cfg = self.cfg
        taus = self._onsets(slot, T[0])
        if len(T) < cfg.freeze_detections or len(taus) == 0:
            return None
        ev = self.slots.evidence(slot, T, Q)
        p_tau, _ = self.slots.planned(slot, taus)
        after = ev.t[None, :] > taus[:, None]
        pred = np.where(after[..., None], p_tau[:, None, :], ev.planned[None])
        err = np.linalg.norm(ev.q[None] - pred, axis=2)
        lag = np.linalg.norm(ev.planned[-1][None] - p_tau, axis=1)
        ok = (err <= self.gate).all(1) & (lag >= max(cfg.freeze_lag_m, self.gate))
        if not ok.any():
            return None
        j = np.flatnonzero(ok)[np.argmax(lag[ok])]
        return FaultFit("freeze", f"holds still {lag[j]:.2f} m behind its moving slot for {ev.t[-1] - taus[j]:.2f} s",
                        float(taus[j]))

    def drift(self, slot, T, Q, *, subset: bool = False) -> FaultFit | None:
        """All detections on a steady drift u·(t - τ) off the slot, |u| <= drift_max_speed_mps;
        ``subset``: the newest and enough others (the worst fitting dropped one by one)."""
        cfg = self.cfg
        keep = np.ones(len(T), bool)
        while keep.sum() >= cfg.drift_detections:
            Tk, Qk = T[keep], Q[keep]
            taus = self._onsets(slot, Tk[0])
            if len(taus) == 0 or np.ptp(Tk) < 0.3:
                return None
            ev = self.slots.evidence(slot, Tk, Qk)
            resid = ev.q - ev.planned
            x = np.maximum(ev.t[None, :] - taus[:, None], 0.0)  # [k, n]
            u = np.einsum("kn,nd->kd", x, resid) / np.maximum((x**2).sum(1), 1e-9)[:, None]  # least squares
            err = np.linalg.norm(resid[None] - x[..., None] * u[:, None, :], axis=2)
            speed = np.linalg.norm(u, axis=1)
            ok = (err <= self.gate).all(1) & (speed <= cfg.drift_max_speed_mps)
            if ok.any():
                j = np.flatnonzero(ok)[np.argmin(err[ok].max(1))]
                return FaultFit("drift", f"{np.linalg.norm(resid[-1]):.2f} m off its slot, drifting at "
                                f"{speed[j]:.2f} m/s", float(taus[j]), keep.copy(), u[j])
            if not subset:
                return None
            j = np.argmin(err.max(1))
            worst = np.argmax(err[j, ev.pre:-1]) if len(Tk) > 1 else -1  # never the newest
            if worst < 0:
                return None
            keep[np.flatnonzero(keep)[worst]] = False
        return None

    def part(self, slot, T, Q) -> PartFit | None:
        """The newest detection and others where a part that came off the slot at one onset τ
        would be: sunk between a drag-limited fall and a free fall."""
        cfg, gate = self.cfg, self.gate
        taus = np.arange(T[-1], T[-1] - cfg.evidence_window_s - 1e-9, -_ONSET_STEP_S)[::-1]
        plan_T, _ = self.slots.planned(slot, T)
        drop = plan_T[:, 2] - Q[:, 2]
        horiz = np.linalg.norm(Q[:, :2] - plan_T[:, :2], axis=1)
        dt = np.maximum(T[None, :] - taus[:, None], 0.0)
        v_lo, tau_lo = _PART_TERMINAL_MPS, _PART_TERMINAL_MPS / G
        lo = v_lo * (dt - tau_lo * (1.0 - np.exp(-dt / tau_lo)))
        fit = (drop[None] >= lo - gate) & (drop[None] <= np.minimum(0.5 * G * dt**2 + gate, cfg.split_drop_m)) \
            & (horiz[None] <= cfg.split_radius_m + gate + cfg.fall_tolerance_mps * dt) & (T[None] > taus[:, None])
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
        across = np.linalg.norm(np.diff(Q[sel, :2], axis=0), axis=1) <= cfg.drift_max_speed_mps * dT + gate
        if drop[-1] < cfg.split_min_separation_m or drop[-1] - drop[sel][0] < 2.0 * cfg.noise_m \
                or not (sinks.all() and across.all()):
            return None
        return PartFit(int(sel.sum()), float(drop[-1]), float(T[sel].min()), sel)
