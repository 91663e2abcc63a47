"""`PlanTracker`: tracking with the show plan: each planned drone is one track, named after it.

A detection of a show drone lies within a few noise widths of its planned slot, and slots sit
~1.85 m apart: giving each detection to its slot is identity for free (no motion model can
match it with a return every few frames). Per frame:

1. associate: every detection (birds aside) is paired, one-to-one, with the planned slots
   within ``plan_gate_sigma × measurement_noise_m`` of it at the detection's own time, and with
   the recently seen drones that may have left their slot (fall, drift, freeze: a wide gate
   around where the drone was last seen, stretched down by a fall since then); one optimal
   assignment (scipy's ``linear_sum_assignment``, per connected part of the gated graph) on the
   slots first, then one of the drones not seen on their slot with the detections left;
2. update: a planned drone seen on its slot learns its offset from the slot; one seen off it
   follows its detections (last position, velocity from consecutive detections) until it is
   back on its slot or unseen for ``plan_follow_s``;
3. the rest (birds, clutter, spare drones) go to the plan-free `Tracker`, whose ids start at
   `FREE_ID_BASE` (never a planned drone's id, never a plan name).

A planned drone's track id is its plan row (0 .. drones-1) for the whole run: it coasts through
gaps (``plan_max_missed_frames``) and comes back with the same id after longer ones.
The output is the same `TrackFrame` as the plan-free tracker's.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from liswarm.config import TrackConfig
from liswarm.constants import G
from liswarm.errors import InputError
from liswarm.tracking.detections import LABELS, Detections
from liswarm.tracking.track_frame import TrackFrame
from liswarm.tracking.track_table import history_rows
from liswarm.tracking.tracker import TABLE_COLUMNS, Tracker, TrackerBase, TrackList

__all__ = ["FREE_ID_BASE", "PlanTracker"]

FREE_ID_BASE = 1_000_000  # first id of the plan-free tracks (planned drones: 0 .. drones-1)
_OFFSET_GAIN = 0.3  # weight of a new on-slot detection in a drone's offset from its slot
_VELOCITY_GAIN = 0.6  # … of a new off-slot velocity estimate in a followed drone's velocity
_MIN_VELOCITY_DT_S = 0.03  # detections closer in time than this give no velocity estimate
_BIRD = LABELS.index("bird")


class PlanTracker(TrackerBase):
    """Tracks the planned drones of a show by their slots; everything else plan-free.

    Args:
        plan: the show plan on the recording's clock: ``positions(t_s) -> [D, 3]`` [m] and
            ``velocities(t_s) -> [D, 3]`` [m/s].
        config: the tracker settings (`TrackConfig`: ``plan_*`` here, the rest for the
            plan-free `Tracker` of the leftover detections).
        keep_history: record every frame for `table()` (turn off for endless streams).

    Attributes:
        gate_m: the slot gate [m] (``plan_gate_sigma × measurement_noise_m``).
        free: the plan-free `Tracker` of the detections no planned drone takes.
    """

    def __init__(self, plan, config: TrackConfig | None = None, *, keep_history: bool = True):
        if not callable(getattr(plan, "positions", None)) or not callable(getattr(plan, "velocities", None)):
            raise InputError(f"track: plan must have positions(t_s) and velocities(t_s), got {type(plan).__name__}")
        self.plan = plan
        self.config = cfg = config or TrackConfig()
        self.gate_m = float(cfg.plan_gate_sigma * cfg.measurement_noise_m)
        self.free = Tracker.from_config(cfg, keep_history=False)
        self.keep_history = keep_history
        self.frame = -1
        self.count = -1  # planned drones (sized on the first frame)
        self._history: list[TrackFrame] = []
        self._off_history: list[np.ndarray] = []  # per frame: which rows are followed off their slot
        self._last: TrackFrame | None = None
        self._tracks: TrackList | None = TrackList()

    @classmethod
    def from_config(cls, config: TrackConfig | None = None, *, plan, keep_history: bool = True) -> PlanTracker:
        """A plan-aided tracker with the settings of ``config``."""
        return cls(plan, config, keep_history=keep_history)

    def _size(self, count: int) -> None:
        self.count = count
        self.born = np.zeros(count, bool)
        self.hits = np.zeros(count, np.int64)
        self.misses = np.zeros(count, np.int64)
        self.age = np.zeros(count, np.int64)
        self.offset = np.zeros((count, 3))  # smoothed detection − slot while on it [m]
        self.off = np.zeros(count, bool)  # followed off its slot
        self.last_pos = np.full((count, 3), np.nan)  # last detection [m] …
        self.last_t = np.full(count, -np.inf)  # … at [s]
        self.velocity = np.zeros((count, 3))  # off its slot: from its detections [m/s]
        self.votes = np.zeros((count, len(LABELS)))
        self.points = np.zeros(count, np.int64)
        self.meas = np.full((count, 3), np.nan)
        self.meas_t = np.full(count, np.nan)

    # ------------------------------------------------------------------ public
    def step(self, detections: Detections, time_s: float, *, frame: int | None = None) -> TrackFrame:
        """Runs one frame; returns every live track (planned drones first) predicted to ``time_s``."""
        if not isinstance(detections, Detections):
            raise InputError(f"tracker.update: expected Detections, got {type(detections).__name__}")
        self.frame = self.frame + 1 if frame is None else int(frame)
        t = float(time_s)
        P = np.asarray(self.plan.positions(t), np.float64).reshape(-1, 3)
        V = np.asarray(self.plan.velocities(t), np.float64).reshape(-1, 3)
        if len(P) != self.count:
            self._size(len(P))
        drone, det, on_slot = self._associate(detections, t, P, V)
        self._update(detections, t, P, V, drone, det, on_slot)
        free = np.ones(len(detections), bool)
        free[det] = False
        rest = self.free.step(_rows(detections, np.flatnonzero(free)), t, frame=self.frame)
        tracks = _concat(self._report(t, P, V), rest)
        if self.keep_history:
            self._history.append(tracks)
            self._off_history.append(np.r_[self.off[tracks.track_id[:len(tracks) - len(rest)]],
                                           np.zeros(len(rest), bool)])
        self._last, self._tracks = tracks, None
        return tracks

    def tied_slots(self, track_ids) -> np.ndarray:
        """The planned drone (plan row) of each track id, int [n] (-1: a plan-free track)."""
        ids = np.asarray(track_ids, np.int64).reshape(-1)
        return np.where((ids >= 0) & (ids < max(self.count, 0)), ids, -1)

    def table(self, *, states: tuple[str, ...] = ("confirmed", "lost"), backfill: bool = True,
              fill_gaps: bool = False) -> dict[str, np.ndarray]:
        """All recorded frames as CSV columns (`TABLE_COLUMNS`); the arguments as `Tracker.table`'s."""
        table, keeps = history_rows(self._history, states=states, backfill=backfill)
        if fill_gaps:
            # a planned drone's coasting on its slot stays (plan + offset); the rest is filled on lines
            on = [((f.track_id < FREE_ID_BASE) & ~off)[k] for f, off, k in zip(self._history, self._off_history, keeps)]
            table = self._fill_gaps(table, np.concatenate(on) if on else np.zeros(0, bool))
        return table

    @staticmethod
    def _fill_gaps(table: dict, on_plan: np.ndarray) -> dict:
        """`interpolate_gaps`, except that a planned drone's coasting on its slot stays: its slot plus
        its offset is far closer to where it flew than a straight line (formation changes curve)."""
        from liswarm.tracking.trajectory import interpolate_gaps

        keep_coast = on_plan & (table["points"] == 0)
        keys = table["track_id"][keep_coast] * (1 << 32) + table["frame"][keep_coast]
        marked = dict(table, points=np.where(keep_coast, 1, table["points"]))  # kept "as measured"
        filled = interpolate_gaps(marked)
        coasted = np.isin(filled["track_id"].astype(np.int64) * (1 << 32) + filled["frame"].astype(np.int64), keys)
        filled["points"] = np.where(coasted, 0, filled["points"])
        # … but not past its last detection (nothing says it was still there)
        ids, frames, seen = filled["track_id"], filled["frame"], filled["points"] > 0
        _, inv = np.unique(ids, return_inverse=True)
        last = np.full(inv.max() + 1 if len(inv) else 0, -1, np.int64)
        np.maximum.at(last, inv[seen], frames[seen].astype(np.int64))
        keep = frames <= last[inv]
        return {name: np.asarray(filled[name])[keep] for name in TABLE_COLUMNS}

    # ----------------------------------------------------------------- private
    def _associate(self, detections: Detections, t: float, P: np.ndarray, V: np.ndarray):
        """One-to-one (drone, detection) pairs and whether each is on the drone's slot."""
        none = np.zeros(0, np.int64)
        usable = np.flatnonzero(detections.label != LABELS[_BIRD])  # a bird is never a planned drone
        if self.count == 0 or len(usable) == 0:
            return none, none, np.zeros(0, bool)
        q, dt = detections.position[usable], detections.time_s[usable] - t
        # round 1: detections on slots; round 2: drones not seen on theirs, with the detections left
        drone1, det1 = _assign(*self._slot_pairs(q, dt, P, V))
        left = np.ones(len(usable), bool)
        left[det1] = False
        d2, c2, k2 = self._follow_pairs(q, detections.time_s[usable], t, P, V)
        pair = left[c2] & ~np.isin(d2, drone1)
        drone2, det2 = _assign(d2[pair], c2[pair], k2[pair])
        on_slot = np.r_[np.ones(len(drone1), bool), np.zeros(len(drone2), bool)]
        return np.r_[drone1, drone2], usable[np.r_[det1, det2]], on_slot

    def _slot_pairs(self, q, dt, P, V):
        """(drone, detection, cost [m²]) of every detection within the gate of a slot at its time."""
        speed = float(np.linalg.norm(V, axis=1).max(initial=0.0))
        reach = self.gate_m + speed * float(np.abs(dt).max(initial=0.0))
        lists = cKDTree(q).query_ball_point(P, reach)
        drone = np.repeat(np.arange(self.count), [len(item) for item in lists])
        det = np.concatenate([np.asarray(item, np.int64) for item in lists]) if len(drone) else np.zeros(0, np.int64)
        d2 = np.sum((P[drone] + V[drone] * dt[det, None] - q[det]) ** 2, axis=1)
        keep = d2 <= self.gate_m**2
        return drone[keep], det[keep], d2[keep]

    def _follow_pairs(self, q, qt, t, P, V):
        """(drone, detection, cost [m²]) of detections where a recently seen drone may be off its slot.

        Around where it would be now (on its slot: slot + offset; off it: last detection moved on
        at its velocity): ``plan_follow_gate_m`` plus ``plan_follow_speed_mps`` per second since
        it was seen, and below that a free fall since then.
        """
        cfg = self.config
        since = t - self.last_t
        recent = np.flatnonzero(self.born & (since <= cfg.plan_follow_s))
        if len(recent) == 0:
            return (np.zeros(0, np.int64),) * 2 + (np.zeros(0),)
        centre = np.where(self.off[recent, None],
                          self.last_pos[recent] + self.velocity[recent] * since[recent, None],
                          P[recent] + self.offset[recent])
        vel = np.where(self.off[recent, None], self.velocity[recent], V[recent])
        span = since[recent] + 0.1  # the frame's detections come up to a frame later
        across = cfg.plan_follow_gate_m + cfg.plan_follow_speed_mps * span
        fall = 0.5 * G * span**2
        lists = cKDTree(q).query_ball_point(centre, across + fall)
        drone = np.repeat(np.arange(len(recent)), [len(item) for item in lists])
        if len(drone) == 0:
            return (np.zeros(0, np.int64),) * 2 + (np.zeros(0),)
        det = np.concatenate([np.asarray(item, np.int64) for item in lists])
        e = q[det] - (centre[drone] + vel[drone] * (qt[det] - t)[:, None])
        up, horizontal = e[:, 2], np.linalg.norm(e[:, :2], axis=1)
        keep = (horizontal <= across[drone]) & (up <= across[drone]) & (up >= -across[drone] - fall[drone])
        return recent[drone[keep]], det[keep], np.sum(e[keep] ** 2, axis=1)

    def _update(self, detections, t, P, V, drone, det, on_slot) -> None:
        """Offsets, followed states and counters of the planned drones after this frame's pairs."""
        hit = np.zeros(self.count, bool)
        hit[drone] = True
        self.age += self.born | hit
        self.born |= hit
        self.hits += hit
        self.misses = np.where(hit, 0, self.misses + self.born)
        q, qt = detections.position[det], detections.time_s[det]
        slot_at_q = P[drone] + V[drone] * (qt - t)[:, None]
        on, off = drone[on_slot], drone[~on_slot]
        fresh = self.hits[on] == 1
        seen_off = q[on_slot] - slot_at_q[on_slot]
        smoothed = (1 - _OFFSET_GAIN) * self.offset[on] + _OFFSET_GAIN * seen_off
        self.offset[on] = np.where(fresh[:, None], seen_off, smoothed)
        self.off[on] = False
        # off its slot: the velocity between its last two detections (the plan's when it just left)
        gap = qt[~on_slot] - self.last_t[off]
        measured = np.where(gap[:, None] > _MIN_VELOCITY_DT_S,
                            (q[~on_slot] - self.last_pos[off]) / np.maximum(gap, _MIN_VELOCITY_DT_S)[:, None],
                            self.velocity[off])
        measured = np.where(np.isfinite(measured), measured, V[off])
        prior = np.where(self.off[off, None], self.velocity[off], V[off])
        self.velocity[off] = (1 - _VELOCITY_GAIN) * prior + _VELOCITY_GAIN * measured
        self.off[off] = True
        self.last_pos[drone], self.last_t[drone] = q, qt
        self.points = np.zeros(self.count, np.int64)
        self.points[drone] = detections.points[det]
        self.meas = np.full((self.count, 3), np.nan)
        self.meas[drone] = q
        self.meas_t = np.full(self.count, np.nan)
        self.meas_t[drone] = qt
        score = detections.score[det]
        sorter = np.argsort(LABELS)
        codes = sorter[np.searchsorted(np.asarray(LABELS), detections.label[det], sorter=sorter)]
        np.add.at(self.votes, (drone, codes), np.where(np.isfinite(score), np.clip(score, 0.0, 1.0), 1.0))
        # a drone unseen for long is on its slot again as far as anyone knows
        self.off &= (t - self.last_t) <= self.config.plan_follow_s

    def _report(self, t: float, P: np.ndarray, V: np.ndarray) -> TrackFrame:
        """The planned drones' live tracks (seen, and missed at most ``plan_max_missed_frames``)."""
        live = np.flatnonzero(self.born & (self.misses <= self.config.plan_max_missed_frames))
        off = self.off[live, None]
        position = np.where(off, self.last_pos[live] + self.velocity[live] * (t - self.last_t[live])[:, None],
                            P[live] + self.offset[live])
        velocity = np.where(off, self.velocity[live], V[live])
        state = np.where(self.misses[live] == 0, 1, 2).astype(np.int8)  # a detection on a plan: confirmed
        votes = self.votes[live]
        decided = votes[:, :2].sum(axis=1)
        winner = np.where(decided > 0, np.argmax(votes[:, :2], axis=1), 2)
        total = np.where(decided > 0, decided, votes.sum(axis=1))
        share = np.divide(votes[np.arange(len(live)), winner], total, out=np.zeros(len(live)), where=total > 0)
        # on its slot a drone is where the plan (plus its seen offset) puts it, to the measurement noise;
        # followed off it, the uncertainty grows with the time since its last detection
        since = np.maximum(t - self.last_t[live], 0.0)
        sigma = self.config.measurement_noise_m + np.where(off[:, 0], self.config.plan_follow_speed_mps * since, 0.0)
        return TrackFrame(t, self.frame, live.astype(np.int64), state, position, velocity, winner.astype(np.int8),
                          share, self.points[live], self.hits[live], self.misses[live], self.age[live],
                          self.meas[live], self.meas_t[live], position_sigma=sigma,
                          last_measurement_s=self.last_t[live].copy())


def _assign(rows: np.ndarray, cols: np.ndarray, cost: np.ndarray):
    """Minimum-cost one-to-one pairs of a sparse gated graph, part by connected part."""
    if len(rows) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    r_ids, r = np.unique(rows, return_inverse=True)
    c_ids, c = np.unique(cols, return_inverse=True)
    nr = len(r_ids)
    graph = coo_matrix((np.ones(len(r)), (r, nr + c)), shape=(nr + len(c_ids),) * 2)
    _, part = connected_components(graph, directed=False)
    edge_part = part[r]
    size = np.bincount(edge_part, minlength=part.max() + 1)
    single = size[edge_part] == 1  # most parts: one drone, one detection
    out_r, out_c = [r[single]], [c[single]]
    multi = np.flatnonzero(~single)
    order = multi[np.argsort(edge_part[multi], kind="stable")]
    bounds = np.flatnonzero(np.diff(edge_part[order])) + 1
    for edges in np.split(order, bounds) if len(order) else []:
        ur, lr = np.unique(r[edges], return_inverse=True)
        uc, lc = np.unique(c[edges], return_inverse=True)
        big = float(cost[edges].max()) * 10.0 + 1.0  # not a pair: never chosen over a real one
        block = np.full((len(ur), len(uc)), big)
        block[lr, lc] = cost[edges]
        i, j = linear_sum_assignment(block)
        real = block[i, j] < big
        out_r.append(ur[i[real]])
        out_c.append(uc[j[real]])
    return r_ids[np.concatenate(out_r)], c_ids[np.concatenate(out_c)]


def _rows(detections: Detections, keep: np.ndarray) -> Detections:
    """The detections of rows ``keep``."""
    return Detections(**{f.name: getattr(detections, f.name)[keep] for f in dataclasses.fields(detections)})


def _concat(planned: TrackFrame, free: TrackFrame) -> TrackFrame:
    """The planned drones' tracks, then the plan-free ones with ids from `FREE_ID_BASE`."""
    columns = {}
    for f in dataclasses.fields(planned):
        if f.name in ("time_s", "frame"):
            continue
        b = getattr(free, f.name)
        if f.name == "track_id":
            b = b + FREE_ID_BASE
        columns[f.name] = np.concatenate([getattr(planned, f.name), b.astype(getattr(planned, f.name).dtype)])
    return TrackFrame(planned.time_s, planned.frame, **columns)
