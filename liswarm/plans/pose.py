"""The LiDAR's pose in the plan frame and the plan clock's offset, and a robust fit of both.

`SensorPose` uses the simulator's convention (`liswarm.sim.config.SensorConfig.rotation`): the
sensor looks along its +x; sensor-to-plan rotation R = yaw · pitch (up) · roll; a point is
``p_plan = R p_sensor + (x, y, z)``. The clock offset is ``plan time = detection time + offset``.

`fit_sensor_pose` registers the first seconds' detections to the plan: (1) a translation that puts
the detections' centroid on the planned drones' centroid (a rotation of 1° about the sensor moves
a show at 185 m by 3 m, more than a slot spacing; the centroid is not aliased by the slot grid),
(2) with ``fit_clock`` a scan of the clock offset, (3) ICP: each detection is paired with the
nearest planned slot at its plan time, then pose (and clock offset) are solved by
``scipy.optimize.least_squares`` with a Huber loss on the fixed pairs, rotating about the
detections' centroid; pairs are re-made until the solution stops moving.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from liswarm.errors import InputError
from liswarm.geometry import sensor_rotation

__all__ = ["PoseFit", "SensorPose", "fit_sensor_pose"]

_BIN_S = 0.01  # detection times are grouped to this; the plan is evaluated once per group [s]


@dataclass(frozen=True)
class SensorPose:
    """Sensor pose in the plan frame: position [m], yaw/pitch/roll [deg] (see the module docstring)."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    yaw: float = 0.0
    pitch: float = 0.0
    roll: float = 0.0

    def rotation(self) -> np.ndarray:
        """Sensor-to-plan rotation [3, 3]."""
        return sensor_rotation(self.yaw, self.pitch, self.roll)

    def matrix(self) -> np.ndarray:
        """Sensor-to-plan homogeneous transform [4, 4]."""
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = self.rotation(), (self.x, self.y, self.z)
        return m

    @classmethod
    def from_matrix(cls, m) -> SensorPose:
        """The pose of a sensor-to-plan transform [4, 4] (pitch within ±90°)."""
        m = np.asarray(m, np.float64)
        r = m[:3, :3]
        pitch = math.asin(max(-1.0, min(1.0, r[2, 0])))
        return cls(float(m[0, 3]), float(m[1, 3]), float(m[2, 3]), math.degrees(math.atan2(r[1, 0], r[0, 0])),
                   math.degrees(pitch), math.degrees(math.atan2(r[2, 1], r[2, 2])))

    @classmethod
    def from_config(cls, section) -> SensorPose | None:
        """The pose of a `liswarm.config.SensorConfig` section, or None when it is the identity
        (sensor at the origin, level, facing +x: points are taken as in the plan frame already)."""
        p, angles = tuple(section.position), (section.yaw_deg, section.pitch_deg, section.roll_deg)
        if all(v == 0.0 for v in (*p, *angles)):
            return None
        return cls(*(float(v) for v in p), *(float(a) for a in angles))

    def to_plan(self, points) -> np.ndarray:
        """Sensor-frame points [N, 3] in the plan frame [m]."""
        return np.asarray(points, np.float64) @ self.rotation().T + (self.x, self.y, self.z)


@dataclass(frozen=True)
class PoseFit:
    """Result of `fit_sensor_pose`.

    Attributes:
        pose: the fitted sensor pose.
        clock_offset_s: plan time minus detection time [s].
        residual_median_m, residual_p90_m: distance of the inlier detections to their slots [m].
        inliers: detections paired with a slot within the final gate, bool [N].
        slots: the planned drone each detection was paired with, int [N] (-1 for outliers).
        iterations: ICP rounds run.
    """

    pose: SensorPose
    clock_offset_s: float
    residual_median_m: float
    residual_p90_m: float
    inliers: np.ndarray
    slots: np.ndarray
    iterations: int


class _Targets:
    """Planned slots at the detections' plan times: per time group, positions and velocities."""

    def __init__(self, plan, times: np.ndarray):
        self.plan = plan
        self.bins, self.group = np.unique(np.round(times / _BIN_S).astype(np.int64), return_inverse=True)
        self.bin_t = self.bins * _BIN_S
        self.dt = times - self.bin_t[self.group]  # within-group time, taken up by the velocity

    def at(self, offset: float):
        pos = self.plan.positions(self.bin_t + offset)  # [T, D, 3]
        vel = self.plan.velocities(self.bin_t + offset)
        return pos, vel

    def nearest(self, pts: np.ndarray, pos: np.ndarray, vel: np.ndarray):
        """Nearest slot of each point [N] and its distance [m], slots moved to each point's exact time."""
        from scipy.spatial import cKDTree

        slot = np.empty(len(pts), np.int64)
        for g in range(len(self.bins)):
            rows = np.nonzero(self.group == g)[0]
            if rows.size:
                _, slot[rows] = cKDTree(pos[g]).query(pts[rows])
        target = pos[self.group, slot] + vel[self.group, slot] * self.dt[:, None]
        return slot, np.linalg.norm(pts - target, axis=1)


def _rotvec_matrix(w: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(w).as_matrix()


def _solve(p0, slot, keep, targets, pos, vel, fit_clock, huber_m):
    """One least-squares solve on fixed pairs: rotation about the centroid, translation, clock."""
    from scipy.optimize import least_squares

    a, s = p0[keep], slot[keep]
    g, dt = targets.group[keep], targets.dt[keep]
    base = pos[g, s] + vel[g, s] * dt[:, None]
    v = vel[g, s]
    c = a.mean(axis=0)

    def residual(x):
        moved = (a - c) @ _rotvec_matrix(x[:3]).T + c + x[3:6]
        tgt = base + v * x[6] if fit_clock else base
        return (moved - tgt).ravel()

    x0 = np.zeros(7 if fit_clock else 6)
    sol = least_squares(residual, x0, loss="huber", f_scale=huber_m, x_scale="jac", max_nfev=50)
    return sol.x, c


def _clock_scan(p, targets, offset, search_s, gate):
    """Offset in ``offset ± search_s`` with the most detections near a slot (a coarse 1-D search)."""
    best, best_score = offset, -1.0
    for o in offset + np.arange(-search_s, search_s + 1e-9, 0.05):
        pos, vel = targets.at(o)
        _, dist = targets.nearest(p, pos, vel)
        score = float(np.minimum(1.0, (gate / np.maximum(dist, 1e-9)) ** 2).sum())
        if score > best_score:
            best, best_score = float(o), score
    return best


def fit_sensor_pose(detections_xyz, detection_times, plan, initial_pose: SensorPose, *, clock_offset_s: float = 0.0,
                    fit_clock: bool = True, clock_search_s: float = 0.5, gate_m: float = 0.8, huber_m: float = 0.1,
                    max_residual_m: float = 0.3, min_inlier_share: float = 0.5, max_iterations: int = 30) -> PoseFit:
    """Fits the sensor pose (and clock offset) by robust registration of detections to a plan.

    Args:
        detections_xyz: detection centres in the sensor frame [m], [N, 3].
        detection_times: their times on the recording's clock [s], [N].
        plan: a `Plan` (``positions(t)``, ``velocities(t)`` for arrays of times).
        initial_pose: the rough pose to start from (within about a slot spacing after the centroid step).
        clock_offset_s: the rough clock offset to start from [s].
        fit_clock: also fit the clock offset (needs a moving formation to be observable).
        clock_search_s: half-width of the coarse clock scan [s].
        gate_m: pairs farther than this from their slot after the coarse steps are outliers [m].
        huber_m: Huber loss scale [m] (about the detection noise).
        max_residual_m: refuse when the inliers' median residual stays above this [m].
        min_inlier_share: refuse when fewer detections than this share end within the gate.
        max_iterations: ICP rounds at most.

    Returns:
        A `PoseFit`.

    Raises:
        InputError: for bad shapes / non-finite input, or when the fit does not reach a small residual.
    """
    d = np.asarray(detections_xyz, np.float64).reshape(-1, 3)
    t = np.asarray(detection_times, np.float64).reshape(-1)
    if d.shape[0] != t.size or d.shape[0] < 10:
        raise InputError(f"sensor pose fit: needs >= 10 detections with one time each, got {d.shape[0]} / {t.size}")
    if not (np.isfinite(d).all() and np.isfinite(t).all()):
        raise InputError("sensor pose fit: detections or times are not finite")
    targets = _Targets(plan, t)
    rot, trans, offset = initial_pose.rotation(), np.array([initial_pose.x, initial_pose.y, initial_pose.z]), \
        float(clock_offset_s)
    # (1) centroids: planned drones at the detections' times vs the detections
    pos, vel = targets.at(offset)
    p = d @ rot.T + trans
    trans = trans + pos.mean(axis=1)[targets.group].mean(axis=0) - p.mean(axis=0)
    p = d @ rot.T + trans
    # (2) the clock, coarsely
    if fit_clock and clock_search_s > 0:
        offset = _clock_scan(p, targets, offset, clock_search_s, gate_m)
    # (3) ICP with a robust loss on fixed pairs
    rounds = 0
    for rounds in range(1, max_iterations + 1):
        pos, vel = targets.at(offset)
        slot, dist = targets.nearest(p, pos, vel)
        keep = dist < max(gate_m, 3 * np.median(dist)) if rounds == 1 else dist < gate_m
        if keep.sum() < 10:
            break
        x, c = _solve(p, slot, keep, targets, pos, vel, fit_clock, huber_m)
        r = _rotvec_matrix(x[:3])
        rot, trans = r @ rot, r @ (trans - c) + c + x[3:6]
        offset += float(x[6]) if fit_clock else 0.0
        p = d @ rot.T + trans
        if np.abs(x[:3]).max() < 1e-7 and np.abs(x[3:6]).max() < 1e-5 and (not fit_clock or abs(x[6]) < 1e-5):
            break
    pos, vel = targets.at(offset)
    slot, dist = targets.nearest(p, pos, vel)
    inliers = dist < gate_m
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rot, trans
    med = float(np.median(dist[inliers])) if inliers.any() else math.inf
    p90 = float(np.percentile(dist[inliers], 90)) if inliers.any() else math.inf
    share = float(inliers.mean())
    if med > max_residual_m or share < min_inlier_share:
        raise InputError(f"sensor pose fit: residual median {med:.2f} m (p90 {p90:.2f} m) with {share:.0%} of "
                         f"{t.size} detections within {gate_m} m of a slot; need <= {max_residual_m} m and >= "
                         f"{min_inlier_share:.0%}: the rough pose, the clock offset or the plan is too far off")
    return PoseFit(SensorPose.from_matrix(m), offset, med, p90, inliers, np.where(inliers, slot, -1), rounds)
