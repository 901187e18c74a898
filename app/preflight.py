"""The pre-flight check: everything that can fail without a vehicle is tried before anything connects or arms.

`fly`, `replay` and `demo` run it first; `check-config` runs the vehicle-free part. Each failure is a
PreflightError carrying one line (what was wrong, what is allowed) and its documented exit code (`Exit`).
"""
from __future__ import annotations

import enum
import logging
import signal
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from app.config import StationConfig, parse_box
from app.ingest import IngestError, classify, first_images, resolve_sequence
from app.pipeline import TRACKER_LOAD_ERRORS, build_tracker
from app.stopping import StopSignal, signals_end_the_run
from flight.control.types import BadUrl
from flight.link.endpoint import parse_url

log = logging.getLogger(__name__)


class Exit(enum.IntEnum):
    """Exit codes of `followme fly / replay / demo / check-config / report` (documented in the README)."""

    OK = 0
    FAILED = 1  # the run started and then failed (the link's safe stop ran); check-config: a file is invalid
    CONFIG = 2  # bad command line or station file (including a link URL the backend cannot use)
    SOURCE = 3  # the video source does not open or its first frame does not decode
    TARGET_BOX = 4  # the start box does not lie inside the first frame
    TRACKER = 5  # the tracker or its weights do not load
    LINK = 6  # the vehicle is not reachable (port refused, no HEARTBEAT, not ready in time)
    # a signal ends the run through the safe stop with 128 + the signal number, as shells report it
    SIGHUP = 128 + signal.SIGHUP
    SIGINT = 128 + signal.SIGINT
    SIGTERM = 128 + signal.SIGTERM


class PreflightError(Exception):
    """One pre-flight failure: `code` is the exit code, the message one line naming what and what is allowed."""

    def __init__(self, code: Exit, message: str) -> None:
        super().__init__(message)
        self.code = code


FIRST_FRAME_TIMEOUT_S = 10.0  # a live source (camera, stream) must deliver its first frame within this


# --- single checks ------------------------------------------------------------------------------------------
def check_url(config: StationConfig, *, allow_sim: bool, origin: str = "link.url") -> None:
    """link.url parses for link.backend (and 'sim' only where the built-in simulator is meant)."""
    url = config.link.url
    if url == "sim":
        if not allow_sim:
            raise PreflightError(Exit.CONFIG, f"{origin} 'sim' is the built-in simulator; use `followme demo` or "
                                              "`followme replay`, or give the vehicle's URL (--url)")
        return
    try:
        endpoint = parse_url(url)
    except BadUrl as exc:
        raise PreflightError(Exit.CONFIG, f"{origin}: {exc}") from None
    backend = config.link.backend or ("mavsdk" if config.link.autopilot == "px4" else "pymavlink")
    if backend == "mavsdk" and endpoint.kind == "tcpin":
        raise PreflightError(Exit.CONFIG, f"{origin} {url!r}: MAVSDK cannot listen on TCP; allowed with backend "
                                          "mavsdk: udpin://, udpout://, tcpout://, serial://")


def _read_first_frame(uri: str, kind: str) -> np.ndarray | None:
    if kind == "gstreamer":
        cap = cv2.VideoCapture(uri[len("gst:"):], cv2.CAP_GSTREAMER)
    elif kind == "camera":
        cap = cv2.VideoCapture(int(uri) if uri.strip().isdigit() else uri)
    elif kind == "stream":
        cap = cv2.VideoCapture(uri, cv2.CAP_FFMPEG)
    else:
        cap = cv2.VideoCapture(uri)
    try:
        if not cap.isOpened():
            return None
        ok, image = cap.read()
        return image if ok and isinstance(image, np.ndarray) and image.ndim == 3 else None
    finally:
        cap.release()


def first_frame(uri: str, timeout_s: float = FIRST_FRAME_TIMEOUT_S) -> np.ndarray:
    """Open the source at `uri` and decode its first frame (BGR); PreflightError(SOURCE) naming why not."""
    try:
        kind = classify(uri)
    except IngestError as exc:
        raise PreflightError(Exit.SOURCE, f"video source: {exc}") from None
    if kind == "folder":
        folder, _ = resolve_sequence(uri)
        files = first_images(folder, 5)
        if not files:
            raise PreflightError(Exit.SOURCE, f"video source {uri!r}: the folder holds no images (nor an img/ "
                                              "folder of them); allowed: a folder of .jpg/.png frames")
        for path in files:
            image = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if image is not None:
                return image
        raise PreflightError(Exit.SOURCE, f"video source {uri!r}: none of its first {len(files)} images decodes "
                                          f"(first: {files[0].name})")
    if kind == "file" and not Path(uri).is_file():
        raise PreflightError(Exit.SOURCE, f"video source {uri!r}: no such file")
    result: list[np.ndarray | None] = []
    # a live source can block inside open() for long: read in a worker and give up after the timeout
    worker = threading.Thread(target=lambda: result.append(_read_first_frame(uri, kind)), daemon=True,
                              name="preflight-source")
    worker.start()
    worker.join(timeout_s if kind in ("camera", "stream", "gstreamer") else max(timeout_s, 60.0))
    if worker.is_alive():
        raise PreflightError(Exit.SOURCE, f"video source {uri!r} ({kind}): no frame within {timeout_s:.0f} s; "
                                          "check that the camera / stream is running and the URL is right")
    if not result or result[0] is None:
        what = "cannot be opened or its first frame does not decode"
        hint = ("; allowed: a video file OpenCV/FFmpeg can decode (mp4, avi, mkv, ...)" if kind == "file"
                else "; check that the camera / stream is running and the URL is right")
        raise PreflightError(Exit.SOURCE, f"video source {uri!r} ({kind}) {what}{hint}")
    return result[0]


def check_box(box_text: str, frame_shape: tuple[int, ...], min_box_px: float, origin: str) -> tuple[float, ...]:
    """The start box in pixels of the first frame; PreflightError(TARGET_BOX) unless it lies inside it."""
    h, w = frame_shape[:2]
    try:
        values, normalized = parse_box(box_text)
    except ValueError as exc:
        raise PreflightError(Exit.CONFIG, f"{origin}: {exc}") from None
    x, y, bw, bh = (values[0] * w, values[1] * h, values[2] * w, values[3] * h) if normalized else values
    tol = 1.0  # pixels: ground-truth boxes often end on the last pixel column
    inside = x >= -tol and y >= -tol and x + bw <= w + tol and y + bh <= h + tol
    if not inside:
        raise PreflightError(Exit.TARGET_BOX, f"{origin} {box_text!r} does not lie inside the {w}x{h} first frame; "
                                              f"allowed: 0 <= x, 0 <= y, x + w <= {w}, y + h <= {h} pixels, or "
                                              "normalized X,Y,W,Hn in 0..1")
    if bw < min_box_px or bh < min_box_px:
        raise PreflightError(Exit.TARGET_BOX, f"{origin} {box_text!r} is smaller than tracker.min_box_px = "
                                              f"{min_box_px:g} px; allowed: width and height >= {min_box_px:g} px")
    return (max(0.0, x), max(0.0, y), min(bw, w - max(0.0, x)), min(bh, h - max(0.0, y)))


def build_checked_tracker(section: Any) -> Any:
    """The configured tracker, exactly as configured; PreflightError(TRACKER) naming why it does not load."""
    try:
        return build_tracker(section)
    except TRACKER_LOAD_ERRORS as exc:
        raise PreflightError(Exit.TRACKER, tracker_problem(section, exc)) from None


def tracker_problem(section: Any, exc: BaseException) -> str:
    """One line: which tracker did not load, why, and what is allowed."""
    if section.name == "nano":
        hint = ("allowed: --nano-model DIR, tracker.nano_model_dir or $FOLLOWME_NANO_MODEL naming a NanoTrack folder, "
                "or none of the three for the NanoTrack v2 shipped with the package")
    elif section.name == "sgdvit" and section.checkpoint:
        hint = (f"allowed: an existing SGDViT checkpoint (tracker.checkpoint = {section.checkpoint!r} / "
                "--checkpoint), or no checkpoint for the shipped weights")
    else:
        hint = "allowed trackers: sgdvit, nano, mil"
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return f"tracker {section.name}: {text}; {hint}"


# --- the whole check --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Preflight:
    """What the check found: the first frame (None for the synthetic world), the start box in its pixels."""

    frame_shape: tuple[int, ...] | None
    box_px: tuple[float, ...] | None


def run_preflight(config: StationConfig, *, allow_sim: bool, box_origin: str = "target.box",
                  url_origin: str = "link.url", source_uri: str | None = None) -> Preflight:
    """URL form, source + first frame, start box inside it. The tracker is built separately (it is kept)."""
    check_url(config, allow_sim=allow_sim, origin=url_origin)
    uri = source_uri if source_uri is not None else config.source.uri
    if uri == "world":
        return Preflight(None, None)
    image = first_frame(uri)
    box = None
    if config.target.box is not None:
        box = check_box(config.target.box, image.shape, config.tracker.min_box_px, box_origin)
    log.info("pre-flight: source %s first frame %dx%d%s", uri, image.shape[1], image.shape[0],
             "" if box is None else f", start box {[round(v, 1) for v in box]}")
    return Preflight(image.shape, box)


def vehicle_free_problems(config: StationConfig, *, load_tracker: bool = True) -> list[str]:
    """`check-config`: the checks that need no vehicle (URL form, source files exist, the tracker loads)."""
    problems = []
    try:
        check_url(config, allow_sim=True)
    except PreflightError as exc:
        problems.append(str(exc))
    uri = config.source.uri
    if uri != "world":
        try:
            kind = classify(uri)
        except IngestError as exc:
            problems.append(f"source.uri: {exc}")
        else:
            if kind == "file" and not Path(uri).is_file():
                problems.append(f"source.uri = {uri!r}: no such file; allowed: an existing video file, a folder "
                                "of images, a camera index, a stream URL or gst:PIPELINE")
    if load_tracker and config.tracker.name != "oracle":
        try:
            build_checked_tracker(config.tracker)
        except PreflightError as exc:
            problems.append(str(exc))
    elif config.tracker.name == "oracle" and config.world is None:
        problems.append("tracker.name = 'oracle': ground truth exists only in the synthetic world (world: section)")
    return problems


def vehicle_free_skipped(config: StationConfig) -> list[str]:
    """What `check-config` leaves to the machine that flies (it opens no camera, stream or vehicle port), one line
    each, so an OK never hides them."""
    notes = []
    uri = config.source.uri
    try:
        kind = classify(uri) if uri != "world" else "world"
    except IngestError:
        kind = "unknown"
    if kind in ("camera", "stream", "gstreamer"):
        notes.append(f"source.uri = {uri!r} ({kind}): not opened here; a run opens it and decodes its first frame "
                     "before anything connects (`replay VIDEO` and `fly --source` put their own in its place)")
    url = config.link.url
    if url != "sim":
        try:
            endpoint = parse_url(url)
        except BadUrl:
            endpoint = None
        if endpoint is not None and endpoint.kind == "serial":
            present = "present" if Path(endpoint.device).exists() else "not present on this machine"
            notes.append(f"link.url = {url!r}: the serial device {endpoint.device} is {present}; no vehicle is "
                         "contacted here (`fly` waits link.connect_timeout_s for its HEARTBEAT)")
        elif endpoint is not None:
            notes.append(f"link.url = {url!r}: the form is valid for the backend; no vehicle is contacted here")
    return notes


def report(command: str, exc: PreflightError) -> int:
    """Print the one-line failure (stderr) and return its exit code."""
    import sys

    where = "cannot reach the vehicle, nothing armed" if exc.code == Exit.LINK else "pre-flight failed, nothing connected"
    print(f"followme {command}: {where}: {exc}", file=sys.stderr)
    return int(exc.code)


def run_guarded(command: str, body: Callable[[], int], records: Callable[[], Any] = lambda: None) -> int:
    """Run a command's body with the stop signals installed and map every way it ends to one line and its exit
    code (no traceback; the log holds it). `records()` names the run folder for the message, if any yet."""
    import sys

    def where() -> str:
        out = records()
        return f"; records in {out}" if out else ""

    with signals_end_the_run():
        try:
            return int(body())
        except PreflightError as exc:
            return report(command, exc)
        except StopSignal as sig:
            print(f"followme {command}: stopped by {sig.name}; the safe stop ran{where()}", file=sys.stderr)
            return sig.exit_code
        except KeyboardInterrupt:
            print(f"followme {command}: interrupted; the safe stop ran{where()}", file=sys.stderr)
            return int(Exit.SIGINT)
        except Exception as exc:
            log.debug("followme %s failed", command, exc_info=True)
            text = str(exc).splitlines()[0] if str(exc) else ""
            print(f"followme {command}: failed after start: {type(exc).__name__}: {text}{where()}", file=sys.stderr)
            return int(Exit.FAILED)


__all__ = ["Exit", "Preflight", "PreflightError", "build_checked_tracker", "check_box", "check_url", "first_frame",
           "report", "run_guarded", "run_preflight", "tracker_problem", "vehicle_free_problems", "vehicle_free_skipped"]
