"""Show plans: where every drone should be at every moment (Skybrush .skyc, zipped CSV, plain CSV).

    from liswarm.plans import read_plan
    plan = read_plan("show.skyc")
    plan.positions(12.5)          # [drones, 3] [m] in the show frame
    plan.drone_names              # ("drone_0", ...)
"""

from __future__ import annotations

from liswarm.plans.csv_plans import read_plain_csv, read_zipped_csv
from liswarm.plans.from_show import plan_from_show
from liswarm.plans.plan import Plan, ShowLocation, elevate_to_cubic
from liswarm.plans.pose import PoseFit, SensorPose, fit_sensor_pose
from liswarm.plans.read import read_plan, read_plan_npz
from liswarm.plans.skyc import read_skyc, write_skyc

__all__ = ["Plan", "PoseFit", "SensorPose", "ShowLocation", "elevate_to_cubic", "fit_sensor_pose", "plan_from_show",
           "read_plain_csv", "read_plan", "read_plan_npz", "read_skyc", "read_zipped_csv", "write_skyc"]
