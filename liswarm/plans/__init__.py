"""Show plans: where every drone should be at every moment (Skybrush .skyc, zipped CSV, plain CSV).

    from liswarm.plans import read_plan
    plan = read_plan("show.skyc")
    plan.positions(12.5)          # [drones, 3] [m] in the show frame
    plan.drone_names              # ("drone_0", ...)
"""

from __future__ import annotations

from liswarm.plans.plan import Plan, ShowLocation, elevate_to_cubic

__all__ = ["Plan", "ShowLocation", "elevate_to_cubic"]
