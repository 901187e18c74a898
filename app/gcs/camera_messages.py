"""What the camera component sends, pure of its state: the message ids it provides, HEARTBEAT (MAV_TYPE_CAMERA),
CAMERA_INFORMATION with the tracking flags, the settings / capture-status answers QGroundControl asks for at
discovery, VIDEO_STREAM_INFORMATION, and the CAMERA_TRACKING_IMAGE_STATUS fields for a pipeline status.

Re-acquisition (`control.follow.lost.reacquire: confirm`): while a candidate waits, the tracking status reports the
candidate's box, the component says CANDIDATE_TEXT once (STATUSTEXT), and a TRACK_RECTANGLE / TRACK_POINT whose
centre lies inside the candidate accepts it; any other selection is a new target, STOP_TRACKING drops the target.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import common as mav2

from app.gcs.camera_commands import finite
from app.operator import OperatorStatus

CAMERA_INFORMATION_ID = mav2.MAVLINK_MSG_ID_CAMERA_INFORMATION  # 259
TRACKING_STATUS_ID = mav2.MAVLINK_MSG_ID_CAMERA_TRACKING_IMAGE_STATUS  # 275
VIDEO_STREAM_INFORMATION_ID = mav2.MAVLINK_MSG_ID_VIDEO_STREAM_INFORMATION  # 269
HEARTBEAT_ID = mav2.MAVLINK_MSG_ID_HEARTBEAT
CAMERA_SETTINGS_ID = mav2.MAVLINK_MSG_ID_CAMERA_SETTINGS  # 260: QGroundControl asks for these two at discovery
CAMERA_CAPTURE_STATUS_ID = mav2.MAVLINK_MSG_ID_CAMERA_CAPTURE_STATUS  # 262
CAMERA_MESSAGE_IDS = (CAMERA_INFORMATION_ID, TRACKING_STATUS_ID, VIDEO_STREAM_INFORMATION_ID, CAMERA_SETTINGS_ID,
                      CAMERA_CAPTURE_STATUS_ID)
TRACKING_FLAGS = mav2.CAMERA_CAP_FLAGS_HAS_TRACKING_RECTANGLE | mav2.CAMERA_CAP_FLAGS_HAS_TRACKING_POINT
NAN = float("nan")


@dataclass(frozen=True)
class VideoStreamInfo:
    """What VIDEO_STREAM_INFORMATION advertises (only when RTP is really streaming)."""

    uri: str  # e.g. "udp://0.0.0.0:5600" as QGroundControl expects for RTP/UDP
    width_px: int
    height_px: int
    fps: float
    bitrate_kbit_s: int
    hfov_deg: float = 0.0


def frame_size(status: OperatorStatus) -> tuple[int, int]:
    return int(status.frame_width_px or 0), int(status.frame_height_px or 0)


def send_heartbeat(encoder: mav2.MAVLink) -> None:
    encoder.heartbeat_send(mav2.MAV_TYPE_CAMERA, mav2.MAV_AUTOPILOT_INVALID, 0, 0, mav2.MAV_STATE_ACTIVE)


def send_camera_information(encoder: mav2.MAVLink, time_boot_ms: int, vendor_name: str, model_name: str,
                            status: OperatorStatus, video_stream: VideoStreamInfo | None) -> None:
    width_px, height_px = frame_size(status)
    flags = TRACKING_FLAGS | (mav2.CAMERA_CAP_FLAGS_HAS_VIDEO_STREAM if video_stream is not None else 0)
    encoder.camera_information_send(
        time_boot_ms,
        list(vendor_name.encode("ascii", "replace")[:32].ljust(32, b"\0")),
        list(model_name.encode("ascii", "replace")[:32].ljust(32, b"\0")),
        0, NAN, NAN, NAN, width_px & 0xFFFF, height_px & 0xFFFF, 0, flags, 0, b"", 0, 0,
    )


def send_camera_settings(encoder: mav2.MAVLink, time_boot_ms: int) -> None:
    encoder.camera_settings_send(time_boot_ms, mav2.CAMERA_MODE_VIDEO, NAN, NAN)  # no zoom or focus control


def send_capture_status(encoder: mav2.MAVLink, time_boot_ms: int) -> None:
    encoder.camera_capture_status_send(time_boot_ms, 0, 0, 0.0, 0, NAN, 0)  # the application records on its own


def send_video_stream_information(encoder: mav2.MAVLink, info: VideoStreamInfo) -> None:
    encoder.video_stream_information_send(
        1, 1, mav2.VIDEO_STREAM_TYPE_RTPUDP, mav2.VIDEO_STREAM_STATUS_FLAGS_RUNNING, info.fps,
        info.width_px, info.height_px, info.bitrate_kbit_s * 1000, 0, int(info.hfov_deg),
        b"followme", info.uri.encode("ascii")[:160],
    )


def has_box(status: OperatorStatus) -> bool:
    box = status.box_norm
    return box is not None and len(box) == 4 and finite(*box)


CANDIDATE_TEXT = "followme: target candidate, confirm"


OUTRUN_TEXT = "followme: target outruns vehicle"  # STATUSTEXT once per episode (ControlLoop.outrun)


def outrun_active(status: OperatorStatus) -> bool:
    """Whether the target outruns the vehicle now (the pipeline's status extra["outrun"])."""
    return bool(((status.extra or {}).get("outrun") or {}).get("active"))


def candidate_box(status: OperatorStatus) -> tuple[float, float, float, float] | None:
    """The re-acquisition candidate waiting for the operator (normalized x, y, w, h), or None."""
    cand = ((status.extra or {}).get("reacquire") or {}).get("candidate") or {}
    box = cand.get("box_norm")
    if box is None or len(box) != 4 or not finite(*box):
        return None
    return (float(box[0]), float(box[1]), float(box[2]), float(box[3]))


def on_candidate(status: OperatorStatus, box_norm: tuple[float, float, float, float]) -> bool:
    """Whether a selection (normalized box) is the operator accepting the waiting candidate: its centre inside."""
    cand = candidate_box(status)
    if cand is None:
        return False
    cx, cy = box_norm[0] + box_norm[2] / 2, box_norm[1] + box_norm[3] / 2
    return cand[0] <= cx <= cand[0] + cand[2] and cand[1] <= cy <= cand[1] + cand[3]


def tracking_status_fields(status: OperatorStatus, mode: int, radius_norm: float) -> dict[str, float | int]:
    """CAMERA_TRACKING_IMAGE_STATUS fields: ACTIVE with the box while the pipeline has a tracked box (also while
    holding; a waiting re-acquisition candidate's box instead), ACTIVE|COASTING while LOST, IDLE with NaN fields
    otherwise. `mode` is the selection's mode."""
    cand = candidate_box(status)
    if cand is not None:
        status = replace(status, box_norm=cand)
    boxed = has_box(status)
    flags = mav2.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE if (boxed or status.state == "LOST") \
        else mav2.CAMERA_TRACKING_STATUS_FLAGS_IDLE
    if status.state == "LOST":
        flags |= mav2.CAMERA_TRACKING_STATUS_FLAGS_COASTING
    if not boxed:
        return {"tracking_status": flags, "tracking_mode": mode if flags else mav2.CAMERA_TRACKING_MODE_NONE,
                "target_data": 0, "point_x": NAN, "point_y": NAN, "radius": NAN, "rec_top_x": NAN,
                "rec_top_y": NAN, "rec_bottom_x": NAN, "rec_bottom_y": NAN}
    x, y, w, h = (min(1.0, max(0.0, float(v))) for v in status.box_norm)  # type: ignore[union-attr]
    return {
        "tracking_status": flags, "tracking_mode": mode,
        "target_data": mav2.CAMERA_TRACKING_TARGET_DATA_IN_STATUS | mav2.CAMERA_TRACKING_TARGET_DATA_RENDERED,
        "point_x": min(1.0, x + w / 2), "point_y": min(1.0, y + h / 2),
        "radius": radius_norm if mode == mav2.CAMERA_TRACKING_MODE_POINT else NAN,
        "rec_top_x": x, "rec_top_y": y, "rec_bottom_x": min(1.0, x + w), "rec_bottom_y": min(1.0, y + h),
    }
