"""`run_pipeline`: a source through `SwarmPipeline` into the output folder of DESIGN.md.

Writes detections.csv, tracks.csv, faults.csv, trajectories.csv, summary.json, config.toml and the
report (report.png, report.html). With truth (simulated input) summary.json gains MOT metrics and
fault matching.
"""

from __future__ import annotations

import itertools
import json
import platform
import time
from pathlib import Path

import numpy as np

from liswarm.config import Config, write_config
from liswarm.errors import InputError
from liswarm.pipeline import STAGES, SwarmPipeline
from liswarm.progress import progress
from liswarm.report.viewer import open_viewer
from liswarm.report.tables import DETECTION_COLUMNS, FAULT_COLUMNS, TRACK_COLUMNS, CsvTable
from liswarm.sources import Source

__all__ = ["run_pipeline"]


def _versions() -> dict:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for name in ("liswarm", "warp-lang", "numpy", "scipy", "torch"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    return out


def _stage_stats(samples: dict[str, list[float]]) -> dict:
    return {
        name: {"median_ms": float(np.median(v)), "p95_ms": float(np.percentile(v, 95)), "frames": len(v)}
        for name, v in samples.items()
        if v
    }


def _reported_tracks(tracks):
    """The rows of a frame's `TrackFrame` that go to tracks.csv: confirmed tracks, hit this frame
    or coasting ("lost")."""
    return tracks.reported()


def run_pipeline(
    source: Source,
    out_dir: str | Path,
    *,
    config: Config | None = None,
    device=None,
    show_progress: bool = True,
    report: bool = True,
    max_frames: int | None = None,
    rerun_path: str | Path | None = None,
) -> dict:
    """Runs every frame of ``source`` and writes the outputs; returns the summary dict."""
    config = config or Config()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_config(config, out)
    pipeline = SwarmPipeline(config, device=device, plan=source.plan)
    viewer = open_viewer(rerun_path)

    timings: dict[str, list[float]] = {name: [] for name in STAGES}
    timings["total"] = []
    hyp_rows: list[np.ndarray] = []  # frame, track_id, x, y, z (kept for metrics and the report)
    hyp_labels: list[np.ndarray] = []
    fault_events = []
    frames = points = 0
    frame_times: list[float] = []
    wall0 = time.perf_counter()

    with CsvTable(out / "detections.csv", DETECTION_COLUMNS) as det_csv, CsvTable(
        out / "tracks.csv", TRACK_COLUMNS
    ) as trk_csv, CsvTable(out / "faults.csv", FAULT_COLUMNS) as flt_csv:
        total = source.frame_count if max_frames is None else min(source.frame_count or max_frames, max_frames)
        frames_in = source.frames if max_frames is None else itertools.islice(source.frames, max_frames)
        results, frames_seen = _results(pipeline, frames_in, config, want_frames=rerun_path is not None)
        t_last = time.perf_counter()
        for result in progress(results, total=total, description="tracking", enabled=show_progress):
            now = time.perf_counter()
            # streamed: the time between results is the sustained per-frame cost
            timings["total"].append((now - t_last) * 1e3)
            t_last = now
            for name, ms in result.timings_ms.items():
                timings.setdefault(name, []).append(ms)
            if frames_seen is not None:
                viewer.log_frame(frames_seen.pop(0), result)
            frames += 1
            points += result.points_in
            frame_times.append(result.time_s)
            index = result.index

            d = result.detections
            if len(d.points):
                det_csv.append(
                    time_s=d.time_s, frame=index, cluster=d.cluster,
                    x=d.position[:, 0], y=d.position[:, 1], z=d.position[:, 2],
                    size_x=d.size[:, 0], size_y=d.size[:, 1], size_z=d.size[:, 2],
                    points=d.points, label=d.label, score=d.score,
                )
            # the tracker's arrays as they are: no per-track objects on the way to the CSV
            shown = _reported_tracks(result.track_frame)
            if len(shown):
                pos, vel, ids = shown.position, shown.velocity, shown.track_id
                labels = shown.label_names.astype(object)
                trk_csv.append(
                    time_s=result.time_s, frame=index, track_id=ids,
                    x=pos[:, 0], y=pos[:, 1], z=pos[:, 2], vx=vel[:, 0], vy=vel[:, 1], vz=vel[:, 2],
                    label=labels, score=shown.score, points=shown.points,
                )
                hyp_rows.append(np.column_stack([np.full(len(ids), index), ids, pos]))
                hyp_labels.append(labels)
            for ev in result.faults:
                flt_csv.append(time_s=ev.time_s, track_id=ev.track_id, kind=ev.kind, x=ev.x, y=ev.y, z=ev.z, detail=ev.detail)
                fault_events.append(ev)

    viewer.close()
    if frames == 0:
        raise InputError(f"{source.description}: no frames to process")

    hyps = np.concatenate(hyp_rows) if hyp_rows else np.zeros((0, 5))
    labels = np.concatenate(hyp_labels) if hyp_labels else np.zeros(0, dtype=object)
    # the offline table: coasting rows, tentative frames of tracks later confirmed, gaps between
    # detections on straight lines; then Gaussian-smoothed into trajectories.csv (paper §3.3)
    offline = _offline_tracks(pipeline.tracker)
    trajectories = _write_trajectories(out / "trajectories.csv", offline, config)

    summary = {
        "input": source.description,
        "frames": frames,
        "points": int(points),
        **_label_counts(hyps, labels),
        "tracks": int(len(np.unique(hyps[:, 1]))) if len(hyps) else 0,
        "faults": len(fault_events),
        "fault_kinds": {k: sum(e.kind == k for e in fault_events) for k in sorted({e.kind for e in fault_events})},
        "timings": _stage_stats(timings),
        "wall_s": time.perf_counter() - wall0,
        "device": pipeline.device,
        "versions": _versions(),
        "config": config.to_dict(),
    }
    if source.truth is not None:
        # exported trajectories (the offline product) and the live filter state (tracks.csv)
        summary["metrics"] = _track_metrics(source.truth, _trajectory_rows(trajectories))
        summary["metrics_live"] = _track_metrics(source.truth, _live_rows(hyps, labels))
    if source.faults is not None:
        summary["fault_match"] = _fault_metrics(source.faults, fault_events)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=_json_default))
    if report:
        from liswarm.report.figures import write_report

        write_report(out, summary=summary, hyps=hyps, labels=labels, faults=fault_events, truth_faults=source.faults)
    return summary


def _results(pipeline, frames, config: Config, *, want_frames: bool):
    """FrameResults of every frame: through the streamed runtime (pinned ring, copy stream, CUDA
    graph) when ``config.runtime.streamed``, else frame by frame. With ``want_frames`` (a viewer
    needs the raw points) the plain path also hands back each frame."""
    if config.runtime.streamed and not want_frames:
        from liswarm.runtime import StreamedRunner

        runner = StreamedRunner(pipeline, ring_size=config.runtime.ring_size, cuda_graph=config.runtime.cuda_graph)
        return runner.run(frames), None
    seen: list = []

    def plain():
        for frame in frames:
            seen.append(frame)
            yield pipeline.step(frame)

    return plain(), (seen if want_frames else None)


def _json_default(value):
    if hasattr(value, "item"):
        return value.item()
    if isinstance(value, (np.ndarray, tuple)):
        return list(value)
    return str(value)


def _label_counts(hyps: np.ndarray, labels: np.ndarray) -> dict:
    """Drone and bird tracks, each track counted once by its majority label over its frames (as
    the offline table decides; a track whose vote changes is not counted as both)."""
    if not len(hyps):
        return {"drones": 0, "birds": 0}
    bird, _ = _bird_majority(hyps[:, 1], labels)
    return {"drones": int(np.sum(~bird)), "birds": int(np.sum(bird))}


def _bird_majority(track_ids: np.ndarray, labels: np.ndarray):
    """(whether "bird" holds more than half of each track's rows [T], track of each row [N])."""
    _, inv = np.unique(track_ids, return_inverse=True)
    bird_share = np.bincount(inv, weights=(np.asarray(labels).astype(str) == "bird").astype(float)) / np.bincount(inv)
    return bird_share > 0.5, inv


def _offline_tracks(tracker) -> dict:
    """The tracker's whole-run table (``fill_gaps``), bird tracks (by majority label) left out."""
    table = tracker.table(fill_gaps=True)
    ids = np.asarray(table["track_id"]).astype(np.int64)
    if len(ids):
        bird, inv = _bird_majority(ids, table["label"])
        keep = ~bird[inv]
    else:
        keep = np.zeros(0, bool)
    return {k: np.asarray(v)[keep] for k, v in table.items()}


def _write_trajectories(path: Path, table: dict, config: Config) -> dict:
    """Writes the smoothed trajectories; returns them (frame, track_id, x, y, z, time_s)."""
    from liswarm.tracking.trajectory import export_trajectories

    rows = {k: np.asarray(table[k]) for k in ("time_s", "frame", "track_id", "x", "y", "z")}
    rows["frame"] = rows["frame"].astype(np.int64)
    rows["track_id"] = rows["track_id"].astype(np.int64)
    smooth = export_trajectories(rows, sigma_frames=config.track.smoothing_sigma_frames) if len(rows["frame"]) else rows
    cols = ("time_s", "frame", "track_id", "x", "y", "z")
    with CsvTable(path, cols) as table_csv:
        if len(smooth["frame"]):
            table_csv.append(**{c: smooth[c] for c in cols})
    return smooth


def _track_metrics(truth: dict, rows: dict) -> dict:
    """MOT metrics of drone tracks (rows: frame, id, x, y, z) against the drones the sensor saw
    (`liswarm.eval.truth.observed_drones`)."""
    from liswarm.eval.mot import score_tracks
    from liswarm.eval.truth import observed_drones

    return score_tracks(observed_drones(truth), rows)


def _live_rows(hyps: np.ndarray, labels: np.ndarray) -> dict:
    drone = np.asarray(labels).astype(str) != "bird"
    return {"frame": hyps[drone, 0].astype(int), "id": hyps[drone, 1].astype(int),
            "x": hyps[drone, 2], "y": hyps[drone, 3], "z": hyps[drone, 4]}


def _trajectory_rows(traj: dict) -> dict:
    return {"frame": np.asarray(traj["frame"]).astype(int), "id": np.asarray(traj["track_id"]).astype(int),
            "x": np.asarray(traj["x"], float), "y": np.asarray(traj["y"], float), "z": np.asarray(traj["z"], float)}


def _fault_metrics(injected: list, detected: list) -> dict:
    from liswarm.eval.faults import match_faults

    return match_faults(injected, detected)
