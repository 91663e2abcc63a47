"""Physical constants shared by the simulator, the tracker and the fault tests (defined once)."""

__all__ = ["G"]

G = 9.81  # standard gravity [m/s²]
