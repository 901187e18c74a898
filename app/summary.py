"""Figures of a run, computed from its flight-log records (so `followme report` and the live run agree).
More in docs/module_notes.md (app.summary).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

ORBIT_ENTRY_S = 10.0  # orbit figures leave out this much of the orbit's start (the entry transient)


def iou_xywh(a: list[float] | None, b: list[float] | None) -> float:
    if a is None or b is None:
        return 0.0
    ax0, ay0, aw, ah = a
    bx0, by0, bw, bh = b
    ix = max(0.0, min(ax0 + aw, bx0 + bw) - max(ax0, bx0))
    iy = max(0.0, min(ay0 + ah, by0 + bh) - max(ay0, by0))
    inter = ix * iy
    union = aw * ah + bw * bh - inter
    return inter / union if union > 0 else 0.0


def success_auc(ious: list[float]) -> float | None:
    if not ious:
        return None
    values = np.asarray(ious, float)
    thresholds = np.linspace(0.0, 1.0, 21)
    return float(np.mean([(values > t).mean() for t in thresholds]))


def _median(values: list[float]) -> float | None:
    finite = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.median(finite)) if finite else None


def _pct(values: list[float], q: float) -> float | None:
    finite = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.percentile(finite, q)) if finite else None


def _truth_centred(r: dict) -> bool:
    """The ground-truth box centre within 15 % of the frame centre on both axes (False: the target not in view)."""
    tb = r.get("truth_box")
    if tb is None:
        return False
    w, h = r.get("width_px") or 1, r.get("height_px") or 1
    return abs((tb[0] + tb[2] / 2) / w - 0.5) <= 0.15 and abs((tb[1] + tb[3] / 2) / h - 0.5) <= 0.15


def _truth_vertical_offset(r: dict) -> float:
    """|vertical offset| of the ground-truth box centre from the frame centre, in image heights (inf: not in view)."""
    tb = r.get("truth_box")
    if tb is None:
        return math.inf
    return abs((tb[1] + tb[3] / 2) / (r.get("height_px") or 1) - 0.5)


def orbit_figures(frames: list[dict]) -> dict[str, Any]:
    """The orbit's radius error, centring and measured angular rate (see the module docstring); {} without one."""
    frames = sorted(frames, key=lambda x: x.get("t_s") or 0.0)
    start = next((i for i, r in enumerate(frames) if r.get("follow_mode") == "orbit"), None)
    if start is None:
        return {}
    t0 = frames[start]["t_s"]
    steady: list[dict] = []
    for r in frames[start:]:
        if r.get("follow_mode") == "follow":
            break
        if "truth_box" in r and r["t_s"] - t0 >= ORBIT_ENTRY_S:
            steady.append(r)
    radius = next((r["desired_range_m"] for r in steady if r.get("desired_range_m")), None)
    err = [abs(r["truth_range_m"] - radius) / radius for r in steady
           if radius and r.get("truth_range_m") is not None]
    times, azimuth = [], []
    for r in steady:
        target, vehicle = r.get("truth_target_ne_m"), (r.get("vehicle") or {}).get("ned_m")
        if target and vehicle and all(math.isfinite(v) for v in (*target, *vehicle[:2])):
            times.append(r["t_s"])
            azimuth.append(math.atan2(vehicle[1] - target[1], vehicle[0] - target[0]))
    rate = None
    if len(times) >= 2 and times[-1] > times[0]:
        rate = math.degrees(float(np.polyfit(times, np.unwrap(azimuth), 1)[0]))
    return {
        "orbit_entry_s": ORBIT_ENTRY_S,
        "orbit_frames": len(steady),
        "orbit_radius_m": radius,
        "orbit_radius_err_frac": _median(err),
        "orbit_radius_err_frac_p95": _pct(err, 95),
        "orbit_radius_err_frac_max": max(err) if err else None,
        "orbit_center_within_15pct_frac": float(np.mean([_truth_centred(r) for r in steady])) if steady else None,
        "orbit_rate_deg_s": rate,
        "orbit_turned_deg": math.degrees(float(np.unwrap(azimuth)[-1] - azimuth[0])) if azimuth else None,
    }


ENGAGE_WINDOW_S = 2.0  # engage_min_forward_m_s looks at this much of the first follow


def engage_min_forward_m_s(frames: list[dict]) -> float | None:
    """The smallest forward command in the frames of the first ENGAGE_WINDOW_S after the first FOLLOWING frame
    (negative: the vehicle was told to back off at engage); None without a command there."""
    frames = sorted(frames, key=lambda x: x.get("t_s") or 0.0)
    t0 = next((r["t_s"] for r in frames if r.get("state") == "FOLLOWING"), None)
    values = [float(r["command"]["forward_m_s"]) for r in frames
              if t0 is not None and t0 <= r["t_s"] <= t0 + ENGAGE_WINDOW_S and (r.get("command") or {}).get("forward_m_s")
              is not None]
    return min(values) if values else None


# where a frame's time went, in order: rendering/decoding, waiting in the mailbox, track(), track() returned ->
# command handed to the link (the controller and its schedule), handed -> setpoint sent; latency_ms spans
# capture to setpoint sent (so it is queue + track + control + send, plus the bookkeeping in between)
TIMING_STAGES = ("capture_ms", "queue_ms", "track_ms", "control_ms", "send_ms", "latency_ms")


def timing_block(frames: list[dict]) -> dict[str, Any]:
    """Per stage of TIMING_STAGES: median, p95 and the number of frames that measured it."""
    block: dict[str, Any] = {}
    for key in TIMING_STAGES:
        values = [float(r[key]) for r in frames if r.get(key) is not None]
        block[key] = {"median": _median(values), "p95": _pct(values, 95), "n": len(values)}
    return block


def summarize(records: list[dict]) -> dict[str, Any]:
    """The run's summary figures (see the module docstring)."""
    frames = [r for r in records if r.get("type") == "frame"]
    end = next((r for r in reversed(records) if r.get("type") == "end"), {})
    follow_states = ("FOLLOWING", "LOST")
    ious: list[float] = []
    centre_ok: list[bool] = []
    vertical_ok: list[bool] = []  # the target's vertical offset within 10 % of the image height (gimbal figure)
    range_err: list[float] = []
    lat: list[float] = []
    engaged = False
    after_engage = 0
    following = 0
    for r in sorted(frames, key=lambda x: x.get("t_s") or 0.0):
        if r.get("latency_ms") is not None:
            lat.append(float(r["latency_ms"]))
        locked = r.get("state") in ("TRACKING",) + follow_states
        truth_known = "truth_box" in r
        if locked and truth_known:
            ious.append(iou_xywh(r.get("box"), r.get("truth_box")) if r.get("truth_box") is not None else 0.0)
        engaged = engaged or r.get("state") == "FOLLOWING"
        if engaged:
            after_engage += 1
            following += r.get("state") == "FOLLOWING"
        # with ground truth, every frame from the first FOLLOWING on counts (a HOLDING vehicle is not centred)
        if (truth_known and engaged) or (not truth_known and r.get("state") in follow_states):
            if truth_known:
                centre_ok.append(_truth_centred(r))
                vertical_ok.append(_truth_vertical_offset(r) <= 0.10)
            elif r.get("offset_x_norm") is not None:
                centre_ok.append(abs(r["offset_x_norm"]) <= 0.15 and abs(r["offset_y_norm"]) <= 0.15)
                vertical_ok.append(abs(r["offset_y_norm"]) <= 0.10)
            if r.get("truth_range_m") is not None and r.get("desired_range_m"):
                range_err.append(abs(r["truth_range_m"] - r["desired_range_m"]) / r["desired_range_m"])
    link = end.get("link_stats") or {}
    ingest = end.get("ingest_stats") or {}
    duration = end.get("follow_wall_s")
    summary: dict[str, Any] = {
        "frames": len(frames),
        "frames_following": following,
        "following_frac": following / after_engage if after_engage else None,
        "success_auc": success_auc(ious),
        "center_within_15pct_frac": float(np.mean(centre_ok)) if centre_ok else None,
        "vertical_within_10pct_frac": float(np.mean(vertical_ok)) if vertical_ok else None,
        "gimbal": end.get("gimbal"),
        # re-acquisition: the end record's counts, with each proposal's decision from the log (app/pipeline/reacquire.py)
        "reacquire": None if end.get("reacquire") is None else {
            **end["reacquire"], "decisions": [{k: r.get(k) for k in ("t_s", "decision", "by", "box", "verification")}
                                              for r in records if r.get("event") == "reacquire_decision"]},
        "gimbal_setpoints_sent": link.get("gimbal_setpoints_sent"),
        "range_err_frac": _median(range_err),
        "range_err_frac_p95": _pct(range_err, 95),
        "range_within_20pct_frac": float(np.mean([e <= 0.2 for e in range_err])) if range_err else None,
        "setpoint_hz": end.get("setpoint_hz", link.get("rate_hz")),
        "latency_ms_median": _median(lat),
        "latency_ms_p95": _pct(lat, 95),
        "frames_dropped": ingest.get("frames_dropped"),
        "frames_skipped_stale": end.get("frames_skipped_stale"),
        "frames_corrupt": ingest.get("frames_corrupt"),
        "tracker_ms_median": _median([r.get("track_ms") for r in frames]),
        "sim_speedup": end.get("speedup"),
        "wall_s": end.get("wall_s"),
        "follow_wall_s": duration,
        "final_state": end.get("final_state"),
        "end_reason": end.get("reason"),
        "error": end.get("error"),
        "transitions": sum(1 for r in records if r.get("type") == "state"),
        "timing": timing_block(frames),
        "setpoint_timing": end.get("setpoint_timing") or {},
        "setpoint_jitter_ms_p99": (end.get("setpoint_timing") or {}).get("jitter_ms_p99"),
        "video_frames_dropped": (end.get("video_stats") or {}).get("video_frames_dropped"),
        "cpu_budget": end.get("cpu_budget"),
        # issue 27: episodes of the target outrunning the vehicle (each logged once), and the engage's smallest
        # forward command (negative: it backed off) over its first ENGAGE_WINDOW_S
        "target_outran_vehicle": sum(1 for r in records if r.get("event") == "target_outruns_vehicle"),
        "engage_min_forward_m_s": engage_min_forward_m_s(frames),
    }
    summary.update(orbit_figures(frames))
    return summary


# the table `demo`, `replay`, `fly` and `report` print (same keys, same rounding)
SUMMARY_KEYS = ("frames", "success_auc", "center_within_15pct_frac", "range_err_frac", "setpoint_hz",
                "latency_ms_median")
TABLE_KEYS = SUMMARY_KEYS + ("orbit_radius_err_frac", "orbit_radius_err_frac_p95", "orbit_center_within_15pct_frac",
                             "orbit_rate_deg_s", "latency_ms_p95", "frames_dropped", "frames_skipped_stale",
                             "video_frames_dropped", "tracker_ms_median",
                             "sim_speedup", "wall_s", "final_state", "end_reason", "error", "landed", "tracker")


# how the table names the keys whose bare names read alike or contradict each other (summary.json keeps the keys)
TABLE_LABELS = {
    "frames_dropped": "frames dropped (busy)",  # tracker busy: replaced in the source's mailbox before tracking
    "frames_skipped_stale": "frames passed over (stale)",  # taken, but a fresher one was due
    "video_frames_dropped": "video frames dropped",  # the recorder's queue was full; the video held the last
    "wall_s": "run wall time (s)",  # the pipeline's run: take-off to the end action
    "final_state": "final state (follow)",  # the application's state; `landed` is the vehicle's
}
OPEN_LOOP_KEYS = ("center_within_15pct_frac", "range_err_frac")  # figures of the closed loop only


def timing_lines(summary: dict[str, Any]) -> list[str]:
    """The timing block as `stage median / p95 ms` lines (empty without one)."""
    block = summary.get("timing") or {}
    lines = []
    for key in TIMING_STAGES:
        row = block.get(key) or {}
        if row.get("n"):
            lines.append(f"  {'time ' + key[:-3] + ' (ms) med/p95':<26} {row['median']:.1f} / {row['p95']:.1f}")
    st = summary.get("setpoint_timing") or {}
    if st:
        # the configured rate is a floor: with link.send_on_new_command each new command also goes out at once
        over = st["achieved_hz"] > 1.02 * st["configured_hz"]
        against = (f"floor {st['configured_hz']:g} Hz, plus each new command at once" if over
                   else f"of {st['configured_hz']:g} Hz")
        lines.append(f"  {'setpoint rate (Hz)':<26} {st['achieved_hz']:.2f} ({against}; p99 jitter "
                     f"{st['jitter_ms_p99']:.1f} ms; {st.get('jitter_vs_median_ms_p99', math.nan):.1f} ms "
                     f"around its median interval {st['interval_ms_median']:.1f} ms)")
    return lines


def summary_table(summary: dict[str, Any]) -> list[str]:
    """The summary as aligned `key value` lines, floats to 3 decimals; absent keys are left out; then the timing
    block."""
    lines = []
    open_loop = bool(summary.get("open_loop"))
    for key in TABLE_KEYS:
        if open_loop and key in OPEN_LOOP_KEYS:
            continue
        if key in summary and (summary[key] is not None or key in SUMMARY_KEYS):
            value = summary[key]
            if isinstance(value, float):
                value = f"{value:.3f}"
            if key == "final_state" and summary.get("landed") is True:
                value = f"{value} (follow ended, then the vehicle landed)"
            lines.append(f"  {TABLE_LABELS.get(key, key):<26} {value}")
    if open_loop:
        lines.append(f"  {'open loop':<26} recorded footage: the camera does not turn with the vehicle, so centring "
                     "and range are no figures of the follow (left out)")
    lines.extend(timing_lines(summary))
    for key in ("log", "video"):
        if summary.get(key):
            lines.append(f"  {key:<26} {summary[key]}")
    for p in summary.get("plots", []) or []:
        lines.append(f"  {'plot':<26} {p}")
    return lines


def print_summary(summary: dict[str, Any], out: Any) -> None:
    """Print the run's table (stdout): the run folder, the figures, the files written."""
    print(f"followme run: {out}")
    print("\n".join(summary_table(summary)))
    print(f"  {'summary':<26} {out}/summary.json")


__all__ = ["OPEN_LOOP_KEYS", "ORBIT_ENTRY_S", "SUMMARY_KEYS", "TABLE_KEYS", "TABLE_LABELS", "TIMING_STAGES", "iou_xywh", "orbit_figures", "print_summary",
           "success_auc", "summarize", "summary_table", "timing_block", "timing_lines"]
