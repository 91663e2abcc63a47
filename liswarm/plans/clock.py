"""`ClockedPlan`: a plan read on the recording's clock (plan time = recording time + offset)."""

from __future__ import annotations

import numpy as np

__all__ = ["ClockedPlan", "on_recording_clock"]


class ClockedPlan:
    """A plan whose times are the recording's: ``positions(t) = plan.positions(t + offset_s)``.

    Args:
        plan: a `liswarm.plans.Plan` (or anything with ``positions`` / ``velocities``).
        offset_s: plan time minus recording time [s] (`liswarm.config.SensorConfig.clock_offset_s`).
    """

    def __init__(self, plan, offset_s: float):
        self.plan = plan
        self.offset_s = float(offset_s)

    def positions(self, t_s) -> np.ndarray:
        return self.plan.positions(np.asarray(t_s, np.float64) + self.offset_s)

    def velocities(self, t_s) -> np.ndarray:
        return self.plan.velocities(np.asarray(t_s, np.float64) + self.offset_s)

    def __getattr__(self, name):  # drone_names, drone_ids, drone_count, start_s, …
        return getattr(self.plan, name)


def on_recording_clock(plan, offset_s: float):
    """``plan`` itself for a zero offset (the same object: nothing changes), else a `ClockedPlan`."""
    if plan is None or offset_s == 0.0:
        return plan
    return ClockedPlan(plan, offset_s)
