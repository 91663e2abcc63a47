"""The one rule by which every preallocated buffer grows (stages, runtime ring, uploads).

Buffers are allocated once and grown geometrically when a frame needs more, so a stream of frames
of slowly varying size reallocates O(log n) times and captured CUDA graphs are rebuilt rarely.
"""

__all__ = ["grown_capacity"]

GROWTH = 1.5  # geometric factor: amortised O(1) reallocation per element


def grown_capacity(need: int, capacity: int) -> int:
    """The capacity to allocate when ``need`` elements do not fit in ``capacity``.

    Args:
        need: elements the next use needs.
        capacity: elements allocated now (0 = nothing yet: allocate exactly ``need``).
    """
    need = int(need)
    if capacity <= 0:
        return need
    return max(need, int(capacity * GROWTH) + 1)
