"""Matching detected fault events to injected (ground-truth) faults."""

from __future__ import annotations

import numpy as np

from liswarm.errors import InputError

__all__ = ["COMPATIBLE", "match_faults", "truth_locator"]

# which detected kinds count as reporting an injected kind
COMPATIBLE = {
    "fall": ("fall",),
    "drift": ("drift",),
    "freeze": ("freeze", "drift"),  # a frozen drone is also off its moving plan
    # the falling part (a new track, which falls), or the three-rotor drone itself sinking off its plan
    "propeller": ("split", "fall", "drift"),
    "vanish": ("vanish",),
}


def match_faults(injected, detected, *, window_s: float = 0.5, radius_m: float = 5.0, early_s: float = 0.2,
                 follow_s: float = 5.0, late_s: float | None = None, locate=None) -> dict:
    """One-to-one matching of detected events to injected faults (optimal, by latency).

    A detected event can report an injected fault when its kind is compatible (`COMPATIBLE`),
    it was raised between ``early_s`` before and ``window_s`` after the fault started, and it lies
    within ``radius_m`` of where the fault started (with ``locate``: or of where the faulty object
    was when the event was raised). Detected events that are not matched but concern a track
    that has a matched event (a fall followed by a vanish), or lie within 2·``radius_m`` of a
    reported fault up to ``follow_s`` after it (a propeller's falling part), are follow-ups, not
    false alarms.

    With ``late_s``, an injected fault not reported within ``window_s`` is *reported late* by its
    first compatible, nearby event up to ``late_s`` after its start; that event (and its
    follow-ups) is no false alarm either.

    Args:
        injected: events with ``time_s, kind, x, y, z`` (objects or mappings; liswarm.sim's
            InjectedFault or rows of its faults.csv).
        detected: events with ``time_s, kind, x, y, z, track_id`` (`liswarm.tracking.FaultEvent`).
        window_s: latest report after the fault start [s].
        radius_m: largest distance between the fault and the report [m].
        early_s: earliest report before the start (clock and filter slack) [s].
        follow_s: how long after a reported fault its consequences are not false alarms [s].
        late_s: latest late report after the fault start [s] (None: no late reports).
        locate: optional ``locate(injected_index, time_s) -> positions [k, 3]`` of the faulty
            object(s) (a drone and its debris) at a time, e.g. from a simulation's truth; the
            distance test then follows the faulty drone instead of its start position.

    Returns:
        dict: ``injected``, ``detected``, ``matched`` (counts), ``latency_s`` (list, per match),
        ``false_alarms`` (count), ``missed`` (count), ``by_kind`` ({kind: [injected, matched]}),
        ``pairs`` (list of (injected index, detected index, latency_s)), ``unmatched_detected``
        (indices of false alarms); with ``late_s`` also ``late`` (count), ``late_pairs`` and
        ``reported_s`` (per injected fault: latency of its first report, strict or late, or None).
    """
    inj = [_row(e, i, "injected") for i, e in enumerate(injected)]
    det = [_row(e, i, "detected") for i, e in enumerate(detected)]
    for row in inj:
        if row["kind"] not in COMPATIBLE:
            raise InputError(f"match_faults: injected[{row['index']}] has unknown kind {row['kind']!r} "
                             f"(valid: {', '.join(COMPATIBLE)})")

    def near(i: int, b: dict) -> bool:
        if np.linalg.norm(inj[i]["xyz"] - b["xyz"]) <= radius_m or locate is None:
            return np.linalg.norm(inj[i]["xyz"] - b["xyz"]) <= radius_m
        where = np.asarray(locate(i, b["time_s"]), np.float64).reshape(-1, 3)
        return bool((np.linalg.norm(where - b["xyz"], axis=1) <= radius_m).any())

    def candidate(i: int, b: dict, latest: float) -> bool:
        latency = b["time_s"] - inj[i]["time_s"]
        return b["kind"] in COMPATIBLE[inj[i]["kind"]] and -early_s <= latency <= latest and near(i, b)

    pairs = _strict_pairs(inj, det, lambda i, b: candidate(i, b, window_s))
    late_pairs = [] if late_s is None else _late_pairs(inj, det, pairs, lambda i, b: candidate(i, b, late_s))
    false = _false_alarms(inj, det, pairs + late_pairs, radius_m=radius_m, follow_s=follow_s)
    by_kind: dict[str, list[int]] = {}
    for i, a in enumerate(inj):
        by_kind.setdefault(a["kind"], [0, 0])[0] += 1
    for i, _, _ in pairs:
        by_kind[inj[i]["kind"]][1] += 1
    out = {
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
    if late_s is not None:
        first = {i: lat for i, _, lat in pairs + late_pairs}
        out.update(late=len(late_pairs), late_pairs=late_pairs,
                   reported_s=[first.get(i) for i in range(len(inj))])
    return out


def _strict_pairs(inj: list[dict], det: list[dict], candidate) -> list[tuple[int, int, float]]:
    """Optimal one-to-one (injected, detected, latency) pairs among the candidates, by latency."""
    from scipy.optimize import linear_sum_assignment

    big = 1e9
    cost = np.full((len(inj), len(det)), big)
    for i, a in enumerate(inj):
        for j, b in enumerate(det):
            if candidate(i, b):
                cost[i, j] = abs(b["time_s"] - a["time_s"])
    if not cost.size:
        return []
    rows, cols = linear_sum_assignment(cost)
    return [(int(i), int(j), float(det[j]["time_s"] - inj[i]["time_s"])) for i, j in zip(rows, cols)
            if cost[i, j] < big]


def _late_pairs(inj: list[dict], det: list[dict], pairs: list, candidate) -> list[tuple[int, int, float]]:
    """Each unmatched injected fault with its first compatible, nearby event not yet taken."""
    late_pairs = []
    taken = {j for _, j, _ in pairs}
    for i in sorted(set(range(len(inj))) - {i for i, _, _ in pairs}):
        late = [j for j, b in enumerate(det) if j not in taken and candidate(i, b)]
        if late:
            j = min(late, key=lambda j: det[j]["time_s"])
            taken.add(j)
            late_pairs.append((i, j, float(det[j]["time_s"] - inj[i]["time_s"])))
    return late_pairs


def _false_alarms(inj: list[dict], det: list[dict], matched: list, *, radius_m: float, follow_s: float) -> list[int]:
    """Detected events neither matched nor a follow-up of a match: the same track again (a fall,
    then a vanish), or near a reported fault soon after its report (the falling part of a
    propeller fault, tracked on its own)."""
    matched_det = {j for _, j, _ in matched}
    matched_tracks = {det[j]["track_id"] for j in matched_det}
    found = [(inj[i], det[j]) for i, j, _ in matched]

    def follow_up(b) -> bool:
        return b["track_id"] in matched_tracks or any(
            0.0 <= b["time_s"] - r["time_s"] <= follow_s and np.linalg.norm(b["xyz"] - r["xyz"]) <= 2 * radius_m
            for _, r in found)

    return [j for j, b in enumerate(det) if j not in matched_det and not follow_up(b)]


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


def truth_locator(truth: dict, injected):
    """``locate(i, time_s) -> positions [k, 3]`` for `match_faults` from a simulation's truth table
    (rows: frame, time_s, object_id, x, y, z): where injected fault ``i``'s drone and its debris
    (``debris object N`` in its detail) were in the frame nearest ``time_s``. A faulty drone of a
    moving formation is metres from where its fault started by the time it is reported."""
    import re

    ids = np.asarray(truth["object_id"]).astype(np.int64)
    times = np.asarray(truth["time_s"], np.float64)
    xyz = np.column_stack([np.asarray(truth[k], np.float64) for k in "xyz"])
    frame_times = np.unique(times)
    objects = []
    for e in injected:
        get = e.get if isinstance(e, dict) else lambda k, d=None, e=e: getattr(e, k, d)
        debris = [int(d) for d in re.findall(r"debris object (\d+)", str(get("detail", "")))]
        objects.append([int(get("object_id", -1))] + debris)

    def locate(i: int, time_s: float) -> np.ndarray:
        if not len(frame_times):
            return np.zeros((0, 3))
        nearest = frame_times[np.argmin(np.abs(frame_times - time_s))]
        return xyz[(times == nearest) & np.isin(ids, objects[i])]

    return locate
