"""Motion models and association costs, chosen by name from registries.

A motion model works per axis: the state of one track is ``k`` derivatives (position, velocity, …)
of each of the three axes, shape [k, 3], and one [k, k] covariance shared by the three axes. Sharing
is exact because process and measurement noise are isotropic, and it makes a batched predict/update
over thousands of tracks a handful of NumPy operations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from liswarm.errors import InputError

__all__ = ["COSTS", "MOTION_MODELS", "MotionModel", "get_cost", "get_motion_model"]


@dataclass(frozen=True)
class MotionModel:
    """A linear motion model of ``order`` derivatives per axis, driven by white noise.

    Attributes:
        name: registry name.
        order: state size per axis (1 position, 2 + velocity, 3 + acceleration).
    """

    name: str
    order: int

    def transition(self, dt: np.ndarray) -> np.ndarray:
        """State transition matrices F(dt), shape [N, k, k] for dt [s] of shape [N]."""
        dt = np.asarray(dt, dtype=np.float64)
        F = np.zeros((len(dt), self.order, self.order))
        for row in range(self.order):
            for col in range(row, self.order):
                power = col - row
                F[:, row, col] = dt**power / _factorial(power)
        return F

    def noise(self, dt: np.ndarray, density: float) -> np.ndarray:
        """Process noise Q(dt) of white noise on the highest derivative, shape [N, k, k].

        ``density`` is the spectral density of that noise (for constant velocity: acceleration,
        m²/s³). Q[i, j] = density · dt^(2k-1-i-j) / ((2k-1-i-j) · (k-1-i)! · (k-1-j)!).
        """
        dt = np.asarray(dt, dtype=np.float64)
        k = self.order
        Q = np.empty((len(dt), k, k))
        for i in range(k):
            for j in range(k):
                power = 2 * k - 1 - i - j
                Q[:, i, j] = density * dt**power / (power * _factorial(k - 1 - i) * _factorial(k - 1 - j))
        return Q

    def predict(self, state: np.ndarray, cov: np.ndarray, dt: np.ndarray, density: float):
        """Predicts states [N, k, 3] and covariances [N, k, k] by dt [s], shape [N].

        The products are spelled out as k broadcast multiply-adds: NumPy's matmul on millions
        of 2×2 matrices is several times slower than this.
        """
        F = self.transition(dt)
        k = self.order
        new_state = sum(F[:, :, j, None] * state[:, None, j, :] for j in range(k))
        FP = sum(F[:, :, j, None] * cov[:, None, j, :] for j in range(k))
        new_cov = sum(FP[:, :, j, None] * F[:, None, :, j] for j in range(k)) + self.noise(dt, density)
        return new_state, new_cov

    def propagate(self, state: np.ndarray, dt: np.ndarray) -> np.ndarray:
        """Predicted states [N, k, 3] only (no covariance), dt [s] may be negative."""
        F = self.transition(dt)
        return sum(F[:, :, j, None] * state[:, None, j, :] for j in range(self.order))


def _factorial(n: int) -> int:
    return 1 if n < 2 else n * _factorial(n - 1)


MOTION_MODELS = {
    "constant_position": MotionModel("constant_position", 1),
    "constant_velocity": MotionModel("constant_velocity", 2),
    "constant_acceleration": MotionModel("constant_acceleration", 3),
}


def get_motion_model(name: str) -> MotionModel:
    """The motion model called ``name``; InputError lists the valid names."""
    if name not in MOTION_MODELS:
        raise InputError(f"track.motion_model: unknown model {name!r} (valid: {', '.join(MOTION_MODELS)})")
    return MOTION_MODELS[name]


def _cost_mahalanobis(d2: np.ndarray, s: np.ndarray) -> np.ndarray:
    # Negative log-likelihood of the innovation (3 axes, variance s each): a broad, coasting track
    # pays for its uncertainty and does not steal a detection that a tight track explains.
    return d2 / s + 3.0 * np.log(s)


def _cost_euclidean(d2: np.ndarray, s: np.ndarray) -> np.ndarray:
    return d2


COSTS = {"mahalanobis": _cost_mahalanobis, "euclidean": _cost_euclidean}


def get_cost(name: str):
    """The association cost ``f(d2 [m²], s [m²]) -> cost`` called ``name``; InputError lists names."""
    if name not in COSTS:
        raise InputError(f"track.cost: unknown cost {name!r} (valid: {', '.join(COSTS)})")
    return COSTS[name]
