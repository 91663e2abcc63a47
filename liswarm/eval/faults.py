"""Matching detected fault events to injected (ground-truth) faults."""

from __future__ import annotations

import numpy as np

from liswarm.errors import InputError

__all__ = ["COMPATIBLE", "match_faults"]

# which detected kinds count as reporting an injected kind
COMPATIBLE = {
    "fall": ("fall",),
    "drift": ("drift",),
    "freeze": ("freeze", "drift"),  # a frozen drone is also off its moving plan
    "propeller": ("split", "fall"),  # the falling part: a new track, which falls
    "vanish": ("vanish",),
}


def match_faults(injected, detected, *, window_s: float = 0.5, radius_m: float = 5.0, early_s: float = 0.2,
                 follow_s: float = 5.0) -> dict:
    """One-to-one matching of detected events to injected faults (optimal, by latency).

    A detected event can report an injected fault when its kind is compatible (`COMPATIBLE`),
    it was raised between ``early_s`` before and ``window_s`` after the fault started, and it lies
    within ``radius_m`` of where the fault started. Detected events that are not matched but
    concern a track that has a matched event (a fall followed by a vanish), or lie within
    2·``radius_m`` of a reported fault up to ``follow_s`` after it (a propeller's falling part),
    are follow-ups, not false alarms.

    Args:
        injected: events with ``time_s, kind, x, y, z`` (objects or mappings; liswarm.sim's
            FaultEvent or rows of its faults.csv).
        detected: events with ``time_s, kind, x, y, z, track_id`` (`liswarm.tracking.FaultEvent`).
        window_s: latest report after the fault start [s].
        radius_m: largest distance between the fault's start and the report [m].
        early_s: earliest report before the start (clock and filter slack) [s].
        follow_s: how long after a reported fault its consequences are not false alarms [s].

    Returns:
        dict: ``injected``, ``detected``, ``matched`` (counts), ``latency_s`` (list, per match),
        ``false_alarms`` (count), ``missed`` (count), ``by_kind`` ({kind: [injected, matched]}),
        ``pairs`` (list of (injected index, detected index, latency_s)), ``unmatched_detected``
        (indices of false alarms).
    """
    from scipy.optimize import linear_sum_assignment

    inj = [_row(e, i, "injected") for i, e in enumerate(injected)]
    det = [_row(e, i, "detected") for i, e in enumerate(detected)]
    for row in inj:
        if row["kind"] not in COMPATIBLE:
            raise InputError(f"match_faults: injected[{row['index']}] has unknown kind {row['kind']!r} "
                             f"(valid: {', '.join(COMPATIBLE)})")
    big = 1e9
    cost = np.full((len(inj), len(det)), big)
    for i, a in enumerate(inj):
        for j, b in enumerate(det):
            latency = b["time_s"] - a["time_s"]
            near = np.linalg.norm(a["xyz"] - b["xyz"]) <= radius_m
            if b["kind"] in COMPATIBLE[a["kind"]] and -early_s <= latency <= window_s and near:
                cost[i, j] = abs(latency)
    pairs = []
    if cost.size:
        rows, cols = linear_sum_assignment(cost)
        pairs = [(int(i), int(j), float(det[j]["time_s"] - inj[i]["time_s"])) for i, j in zip(rows, cols)
                 if cost[i, j] < big]
    matched_det = {j for _, j, _ in pairs}
    matched_tracks = {det[j]["track_id"] for j in matched_det}
    found = [inj[i] for i, _, _ in pairs]

    def follow_up(b) -> bool:
        # the same track again (a fall, then a vanish), or near a reported fault soon after it
        # (the falling part of a propeller fault, tracked on its own)
        return b["track_id"] in matched_tracks or any(
            0.0 <= b["time_s"] - a["time_s"] <= follow_s and np.linalg.norm(b["xyz"] - a["xyz"]) <= 2 * radius_m
            for a in found)

    false = [j for j, b in enumerate(det) if j not in matched_det and not follow_up(b)]
    by_kind: dict[str, list[int]] = {}
    for i, a in enumerate(inj):
        by_kind.setdefault(a["kind"], [0, 0])[0] += 1
    for i, _, _ in pairs:
        by_kind[inj[i]["kind"]][1] += 1
    return {
        "injected": len(inj),
        "detected": len(det),
        "matched": len(pairs),
        "latency_s": [p[2] for p in pairs],
        "false_alarms": len(false),
        "missed": len(inj) - len(pairs),
        "by_kind": by_kind,
        "pairs": pairs,
        "unmatched_detected": false,
    }


def _row(event, index: int, which: str) -> dict:
    get = event.get if isinstance(event, dict) else lambda k, d=None: getattr(event, k, d)
    try:
        xyz = np.array([float(get("x")), float(get("y")), float(get("z"))])
        time_s = float(get("time_s"))
        kind = str(get("kind"))
    except (TypeError, ValueError):
        raise InputError(f"match_faults: {which}[{index}] needs numeric time_s, x, y, z and a kind") from None
    track = get("track_id", None)
    return {"index": index, "time_s": time_s, "kind": kind, "xyz": xyz,
            "track_id": ("none", index) if track is None else int(track)}
