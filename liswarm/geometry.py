"""Rigid-body conventions shared by the simulator's sensor, the [sensor] pose and the plan pose fit."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["sensor_rotation"]


def sensor_rotation(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """Sensor-to-world rotation [3, 3]: boresight +x, then roll, pitch (up) and yaw.

    ``world = R @ p_sensor + position`` with ``R = yaw @ pitch @ roll``; a positive pitch lifts the
    boresight (+x) towards +z.
    """
    cy, sy = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    cp, sp = math.cos(math.radians(pitch_deg)), math.sin(math.radians(pitch_deg))
    cr, sr = math.cos(math.radians(roll_deg)), math.sin(math.radians(roll_deg))
    yaw = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    pitch = np.array([[cp, 0, -sp], [0, 1, 0], [sp, 0, cp]])
    roll = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return yaw @ pitch @ roll
