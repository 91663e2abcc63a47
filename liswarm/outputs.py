"""`run_pipeline`: a source through `SwarmPipeline` into the output folder of DESIGN.md.

Writes detections.csv, tracks.csv, faults.csv, trajectories.csv, summary.json, config.toml and the
report (report.png, report.html); with a plan also drones.csv (`liswarm.conformance`). With truth
(simulated input) summary.json gains MOT metrics and fault matching. The folder is written whole
at the end (`liswarm.output_folder`), or in place for a live source; Ctrl-C ends the run with the
rows so far, the trajectories of what was seen and a summary marked ``"interrupted": true``, then
raises `liswarm.errors.Interrupted`.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from liswarm.config import Config, write_config
from liswarm.errors import InputError, Interrupted
from liswarm.output_folder import OutputFolder, check_output_folder
from liswarm.pipeline import STAGES, SwarmPipeline
from liswarm.progress import phase, progress
from liswarm.report.viewer import open_viewer
from liswarm.run_summary import (DroppedRows, distinct_drones, live_coverage, row_counts, stage_stats, track_metrics,
                                 versions, write_summary)
from liswarm.sources import Source
from liswarm.row_filter import TRACK_ROW_MODES, ChangedTrackRows
from liswarm.tables import DETECTION_COLUMNS, FAULT_COLUMNS, TRACK_COLUMNS, TRAJECTORY_COLUMNS, CsvTable, ParquetParts

__all__ = ["FAULT_LATE_S", "FAULT_WINDOW_S", "run_pipeline"]

FAULT_WINDOW_S = 1.0  # a fault reported this soon after it was injected is found on time [s]
FAULT_LATE_S = 10.0  # … up to this late, it is found late (a vanish is only sure after seconds) [s]


@dataclass
class _RunRecord:
    """What the frame loop saw: counts, stage times, the reported track rows and fault events."""

    frames: int = 0
    points: int = 0
    timings: dict = field(default_factory=lambda: {name: [] for name in (*STAGES, "total")})
    hyp_rows: list = field(default_factory=list)  # frame, track_id, x, y, z (for metrics and the report)
    hyp_labels: list = field(default_factory=list)
    hyp_live: list = field(default_factory=list)  # measured (1/0), seconds since the last detection
    det_rows: list = field(default_factory=list)  # frame, time_s, x, y, z of detections (truth runs: the oracle)
    keep_detections: bool = False
    fault_events: list = field(default_factory=list)
    dropped: DroppedRows = field(default_factory=DroppedRows)
    interrupted: bool = False

    def hyps(self) -> tuple[np.ndarray, np.ndarray]:
        hyps = np.concatenate(self.hyp_rows) if self.hyp_rows else np.zeros((0, 5))
        labels = np.concatenate(self.hyp_labels) if self.hyp_labels else np.zeros(0, dtype=object)
        return hyps, labels

    def live(self) -> np.ndarray:
        """[N, 2] beside `hyps`: measured this frame (1/0), age of the last detection [s]."""
        return np.concatenate(self.hyp_live) if self.hyp_live else np.zeros((0, 2))

    def detections(self) -> dict:
        rows = np.concatenate(self.det_rows) if self.det_rows else np.zeros((0, 5))
        return {"frame": rows[:, 0].astype(np.int64), "time_s": rows[:, 1], "x": rows[:, 2], "y": rows[:, 3],
                "z": rows[:, 4]}


class _RowWriters:
    """detections.csv, tracks.csv and faults.csv, one frame's rows at a time."""

    def __init__(self, folder: Path, *, flush: bool, conformance=None, track_rows: str = "every",
                 parquet_rotate_s: float | None = None):
        self.flush = flush  # in place: each frame's rows reach the file (a reader follows the run)
        self.conformance = conformance  # with a plan: per planned drone, and the tracks' plan names
        if parquet_rotate_s is None:
            self.detections = CsvTable(folder / "detections.csv", DETECTION_COLUMNS)
            self.tracks = CsvTable(folder / "tracks.csv", TRACK_COLUMNS)
        else:  # long runs: Parquet parts of parquet_rotate_s seconds each
            self.detections = ParquetParts(folder, "detections", DETECTION_COLUMNS, parquet_rotate_s)
            self.tracks = ParquetParts(folder, "tracks", TRACK_COLUMNS, parquet_rotate_s)
        self.faults = CsvTable(folder / "faults.csv", FAULT_COLUMNS)
        if track_rows not in TRACK_ROW_MODES:
            raise InputError(f"--track-rows: unknown mode {track_rows!r} (valid: {', '.join(TRACK_ROW_MODES)})")
        self.changed = ChangedTrackRows() if track_rows == "changed" else None

    def write(self, result, record: _RunRecord) -> None:
        index, d = result.index, result.detections
        if len(d.points):
            self.detections.append(
                time_s=d.time_s, frame=index, cluster=d.cluster,
                x=d.position[:, 0], y=d.position[:, 1], z=d.position[:, 2],
                size_x=d.size[:, 0], size_y=d.size[:, 1], size_z=d.size[:, 2],
                points=d.points, label=d.label, score=d.score,
            )
            if record.keep_detections:
                record.det_rows.append(np.column_stack([np.full(len(d.points), index), d.time_s, d.position]))
        # the tracker's arrays as they are: no per-track objects on the way to the CSV
        # confirmed tracks, hit this frame or coasting ("lost")
        shown = result.track_frame.reported()
        plan_names = self.conformance.update(result) if self.conformance is not None else ""
        if len(shown):
            pos, vel, ids = shown.position, shown.velocity, shown.track_id
            labels = shown.label_names.astype(object)
            measured = shown.measured.astype(np.int64)  # 1: this frame's detection, 0: coasting prediction
            keep = np.ones(len(ids), bool) if self.changed is None else self.changed.keep(shown)  # --track-rows
            if keep.any():
                self.tracks.append(
                    time_s=result.time_s, frame=index, track_id=ids[keep],
                    x=pos[keep, 0], y=pos[keep, 1], z=pos[keep, 2], vx=vel[keep, 0], vy=vel[keep, 1],
                    vz=vel[keep, 2], label=labels[keep], score=shown.score[keep], points=shown.points[keep],
                    measured=measured[keep], sigma_m=shown.position_sigma[keep],
                    plan_drone=np.broadcast_to(np.asarray(plan_names, dtype=object), ids.shape)[keep],
                )
            record.hyp_rows.append(np.column_stack([np.full(len(ids), index), ids, pos]))
            record.hyp_labels.append(labels)
            record.hyp_live.append(np.column_stack([measured, result.time_s - shown.last_measurement_s]))
        for ev in result.faults:
            self.faults.append(time_s=ev.time_s, track_id=ev.track_id, kind=ev.kind, x=ev.x, y=ev.y, z=ev.z,
                               detail=ev.detail)
            record.fault_events.append(ev)
        if self.flush:
            for table in (self.detections, self.tracks, self.faults):
                table.flush()

    def close(self) -> None:
        for table in (self.detections, self.tracks, self.faults):
            table.close()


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
    in_place: bool | None = None,
    observers: tuple = (),
    track_rows: str = "every",
    parquet_rotate_s: float | None = None,
    rerun_connect: str | None = None,
    rerun_spawn: bool = False,
) -> dict:
    """Runs every frame of ``source`` and writes the outputs; returns the summary dict.

    Args:
        source: the frames (and, for simulated input, the truth).
        out_dir: the output folder (`liswarm.output_folder.check_output_folder` rules).
        config: the effective configuration (default: `Config()`).
        device: Warp device for the kernels and the classifier.
        show_progress: a progress bar and a line per phase on stderr.
        report: also write report.png and report.html.
        max_frames: stop after this many frames.
        rerun_path: also write a rerun .rrd recording there.
        in_place: write into ``out_dir`` as the run goes (summary.json ``"complete": false`` until it
            ends) instead of staging it and moving it into place at the end; None = ``source.live``.
        observers: objects told of each `FrameResult` (``on_frame(result)``) and of the summary
            before it is written (``finish(summary)``, which may add keys), e.g. the live status
            line and the zone alerts (`liswarm.live.session`).
        track_rows: "every" (a row per reported track per frame) or "changed" (only when a track
            is measured or changes state or label; `liswarm.row_filter`).
        parquet_rotate_s: write detections and tracks as Parquet parts of this many seconds
            (`liswarm.tables.ParquetParts`) instead of CSV.
        rerun_connect, rerun_spawn: a live Rerun view (`liswarm.report.viewer.open_viewer`).

    Raises:
        InputError: an unusable output folder, a bad input, or no frame at all.
        Interrupted: Ctrl-C during the frame loop (after the folder was written).
    """
    config = config or Config()
    check_output_folder(out_dir, option="output folder")
    folder = OutputFolder(out_dir, in_place=source.live if in_place is None else in_place)
    try:
        viewer = open_viewer(rerun_path, connect=rerun_connect, spawn=rerun_spawn)
        writers = _RowWriters(folder.path, flush=folder.in_place, track_rows=track_rows,
                              parquet_rotate_s=parquet_rotate_s)
        summary = _run(source, folder, config, device=device, show_progress=show_progress, report=report,
                       max_frames=max_frames, writers=writers, viewer=viewer, observers=tuple(observers))
    except BaseException:
        folder.discard()
        raise
    finally:
        if source.receiver is not None:
            source.receiver.close()
    folder.commit()
    if summary["interrupted"]:
        raise Interrupted(summary["frames"])
    return summary


def _run(source: Source, folder: OutputFolder, config: Config, *, device, show_progress: bool, report: bool,
         max_frames: int | None, writers: _RowWriters, viewer, observers: tuple) -> dict:
    out = folder.path
    write_config(config, out)
    if folder.in_place:
        write_summary(out / "summary.json", {"input": source.description, "complete": False, "interrupted": False})
    with phase("loading the pipeline", enabled=show_progress):
        pipeline = SwarmPipeline(config, device=device, plan=source.plan, level_points=not source.world_frame)
    wall0 = time.perf_counter()
    conformance = None
    if pipeline.plan is not None:
        from liswarm.conformance import PlanConformance

        conformance = PlanConformance(pipeline.plan, config)
    writers.conformance = conformance  # known once the pipeline holds the plan on the recording's clock
    try:
        record = _frame_loop(pipeline, source, writers, viewer, observers, max_frames=max_frames,
                             show_progress=show_progress and not source.live)  # live: a status line instead
    finally:
        writers.close()
        viewer.close()
        if source.receiver is not None:
            source.receiver.close()
    if record.frames == 0 and not record.interrupted and not source.live:
        raise InputError(f"{source.description}: no frames to process")  # live: summary.json says what came
    message = record.dropped.message()
    if message:
        import sys

        print(f"liswarm: {message}", file=sys.stderr)
    # the offline table: coasting rows, tentative frames of tracks later confirmed, gaps between
    # detections on straight lines; then Gaussian-smoothed into trajectories.csv (paper §3.3)
    with phase("trajectories", enabled=show_progress):
        trajectories = _write_trajectories(out / "trajectories.csv", _offline_tracks(pipeline.tracker), config)
    summary = _summary(source, record, pipeline, config, wall0)
    if conformance is not None:
        summary["plan_drones"] = conformance.write(out / "drones.csv")
    if source.receiver is not None:
        summary["live"] = source.receiver.stats.as_dict()
    for observer in observers:
        observer.finish(summary)
    if not record.interrupted:  # metrics of part of a show against the whole show's truth mislead
        _score(summary, source, record, pipeline, trajectories, show_progress=show_progress)
    write_summary(out / "summary.json", summary)
    if report and not record.interrupted and record.frames:
        from liswarm.report.figures import write_report

        hyps, labels = record.hyps()
        with phase("report", enabled=show_progress):
            write_report(out, summary=summary, hyps=hyps, labels=labels, faults=record.fault_events,
                         truth_faults=source.faults, conformance=conformance)
    return summary


def _frame_loop(pipeline, source: Source, writers: _RowWriters, viewer, observers: tuple, *, max_frames,
                show_progress) -> _RunRecord:
    """Every frame through the pipeline into the row writers; Ctrl-C ends it with what was seen."""
    record = _RunRecord(keep_detections=source.truth is not None)
    total = source.frame_count if max_frames is None else min(source.frame_count or max_frames, max_frames)
    frames_in = source.frames if max_frames is None else itertools.islice(source.frames, max_frames)
    results = pipeline.run(frames_in)
    t_last = time.perf_counter()
    bar = progress(results, total=total, description="tracking", enabled=show_progress)
    try:
        for result in bar:
            now = time.perf_counter()
            # streamed: the time between results is the sustained per-frame cost
            record.timings["total"].append((now - t_last) * 1e3)
            t_last = now
            for name, ms in result.timings_ms.items():
                record.timings.setdefault(name, []).append(ms)
            viewer.log_frame(result.frame, result)
            writers.write(result, record)
            for observer in observers:
                observer.on_frame(result)
            record.dropped.add(result.frame)
            record.frames += 1
            record.points += result.points_in
    except KeyboardInterrupt:
        record.interrupted = True
    finally:
        bar.close()
        close = getattr(results, "close", None)
        if close is not None:  # the streamed runtime's threads stop here
            close()
    return record


def _summary(source: Source, record: _RunRecord, pipeline, config: Config, wall0: float) -> dict:
    """summary.json without the truth metrics (`_score`)."""
    hyps, labels = record.hyps()
    events = record.fault_events
    return {
        "input": source.description,
        "complete": not record.interrupted,
        "interrupted": record.interrupted,
        "frames": record.frames,
        "points": int(record.points),
        # an estimate of distinct drones (not of tracks: a drone's track that broke in two is one drone)
        "drones": distinct_drones(hyps, np.where(_ever_clutter(hyps[:, 1], labels) if len(hyps) else [],
                                                 "clutter", labels), record.live()),
        **_label_counts(hyps, labels),
        "tracks": int(len(np.unique(hyps[:, 1]))) if len(hyps) else 0,
        "track_rows": row_counts(record.live()),
        "faults": len(events),
        "fault_kinds": {k: sum(e.kind == k for e in events) for k in sorted({e.kind for e in events})},
        "dropped_rows": record.dropped.summary(),
        "timings": stage_stats(record.timings),
        "wall_s": time.perf_counter() - wall0,
        "device": pipeline.device,
        "versions": versions(),
        "config": config.to_dict(),
    }


def _score(summary: dict, source: Source, record: _RunRecord, pipeline, trajectories: dict, *,
           show_progress: bool) -> None:
    """Adds MOT metrics and fault matching against the source's truth (when it has one)."""
    if source.truth is not None:
        hyps, labels = record.hyps()
        with phase("tracking metrics (MOT, HOTA)", enabled=show_progress):
            # exported trajectories (the offline product), the live output (tracks.csv): its measured
            # rows, their coverage, all its rows as before; and the ceiling of this run's detections
            live, config = record.live(), pipeline.config
            summary["metrics"] = track_metrics(source.truth, _trajectory_rows(trajectories))
            summary["metrics_live"] = track_metrics(source.truth, _live_rows(hyps, labels, live[:, 0] > 0))
            summary["live_coverage"] = live_coverage(source.truth, _live_rows(hyps, labels, live[:, 1] <= 1.0))
            summary["metrics_live_all_rows"] = track_metrics(source.truth, _live_rows(hyps, labels), hota=False)
            summary["metrics_oracle"] = _oracle_metrics(source.truth, record.detections(), config)
        if summary["metrics"] is None:
            summary["metrics_note"] = "no drone in view: tracking metrics are undefined (null)"
    if source.faults is not None:
        from liswarm.eval.faults import match_faults, truth_locator

        with phase("fault matching", enabled=show_progress):
            # on time: within FAULT_WINDOW_S of the injection (the show-plan issue's target is 1 s after
            # the observable onset, which is never before it); later reports of the same fault are
            # counted apart as late, not as false alarms
            locate = truth_locator(source.truth, source.faults) if source.truth is not None else None
            summary["fault_match"] = match_faults(source.faults, record.fault_events, window_s=FAULT_WINDOW_S,
                                                  late_s=FAULT_LATE_S, locate=locate)


def _label_counts(hyps: np.ndarray, labels: np.ndarray) -> dict:
    """Drone, bird and clutter tracks, each track counted once by its majority label over its
    frames (as the offline table decides; a track whose vote changes is not counted twice).
    "birds" stays the bird track count, as before."""
    if not len(hyps):
        return {"drone_tracks": 0, "bird_tracks": 0, "clutter_tracks": 0, "birds": 0}
    bird, inv = _bird_majority(hyps[:, 1], labels)
    clutter = np.zeros(len(bird), bool)
    clutter[inv[_ever_clutter(hyps[:, 1], labels)]] = True
    counts = {"drone_tracks": int(np.sum(~bird & ~clutter)), "bird_tracks": int(np.sum(bird & ~clutter)),
              "clutter_tracks": int(np.sum(clutter))}
    return {**counts, "birds": counts["bird_tracks"]}


def _bird_majority(track_ids: np.ndarray, labels: np.ndarray):
    """(whether "bird" holds more than half of each track's rows [T], track of each row [N])."""
    return _majority(track_ids, labels, "bird")


def _ever_clutter(track_ids: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Rows [N] of tracks that were labelled clutter in any frame."""
    track_ids = np.asarray(track_ids)
    return np.isin(track_ids, track_ids[np.asarray(labels).astype(str) == "clutter"])


def _majority(track_ids: np.ndarray, labels: np.ndarray, name: str):
    """(whether ``name`` holds more than half of each track's rows [T], track of each row [N])."""
    _, inv = np.unique(track_ids, return_inverse=True)
    share = np.bincount(inv, weights=(np.asarray(labels).astype(str) == name).astype(float)) / np.bincount(inv)
    return share > 0.5, inv


def _offline_tracks(tracker) -> dict:
    """The tracker's whole-run table (``fill_gaps``), bird tracks (by majority label) and clutter
    tracks (any row judged clutter: static structure never becomes a drone again) left out."""
    table = tracker.table(fill_gaps=True)
    ids = np.asarray(table["track_id"]).astype(np.int64)
    if len(ids):
        bird, inv = _bird_majority(ids, table["label"])
        keep = ~bird[inv] & ~_ever_clutter(ids, table["label"])
    else:
        keep = np.zeros(0, bool)
    return {k: np.asarray(v)[keep] for k, v in table.items()}


def _write_trajectories(path: Path, table: dict, config: Config) -> dict:
    """Writes the smoothed trajectories; returns them (frame, track_id, x, y, z, time_s)."""
    from liswarm.tracking.trajectory import export_trajectories

    if config.track.link_max_gap_frames > 0 and len(table["frame"]):
        # one drone, one id: a track that starts where an ended one's neighbours carried it continues it
        from liswarm.tracking.linking import link_tracklets

        table = link_tracklets(table, max_gap_frames=config.track.link_max_gap_frames,
                               max_distance_m=config.track.link_distance_m)
    rows = {k: np.asarray(table[k]) for k in TRAJECTORY_COLUMNS}
    rows["frame"] = rows["frame"].astype(np.int64)
    rows["track_id"] = rows["track_id"].astype(np.int64)
    smooth = export_trajectories(rows, sigma_frames=config.track.smoothing_sigma_frames) if len(rows["frame"]) else rows
    with CsvTable(path, TRAJECTORY_COLUMNS) as table_csv:
        if len(smooth["frame"]):
            table_csv.append(**{c: smooth[c] for c in TRAJECTORY_COLUMNS})
    return smooth


def _oracle_metrics(truth: dict, detections: dict, config: Config) -> dict | None:
    """The ceiling of this run's detections: truth association, the pipeline's own filling."""
    from liswarm.eval.oracle import truth_associated_rows
    from liswarm.tracking.trajectory import export_trajectories

    rows = truth_associated_rows(truth, detections)
    if len(rows["frame"]):
        rows = export_trajectories(rows, sigma_frames=config.track.smoothing_sigma_frames)
    return track_metrics(truth, _trajectory_rows(rows), hota=False)


def _live_rows(hyps: np.ndarray, labels: np.ndarray, keep: np.ndarray | None = None) -> dict:
    """Drone rows of the live output (birds and clutter left out), only where ``keep``."""
    drone = ~np.isin(np.asarray(labels).astype(str), ("bird", "clutter"))
    if keep is not None:
        drone &= keep
    return {"frame": hyps[drone, 0].astype(int), "id": hyps[drone, 1].astype(int),
            "x": hyps[drone, 2], "y": hyps[drone, 3], "z": hyps[drone, 4]}


def _trajectory_rows(traj: dict) -> dict:
    return {"frame": np.asarray(traj["frame"]).astype(int), "id": np.asarray(traj["track_id"]).astype(int),
            "x": np.asarray(traj["x"], float), "y": np.asarray(traj["y"], float), "z": np.asarray(traj["z"], float)}
