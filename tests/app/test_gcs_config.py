"""GcsConfig: strict keys, ranges with the key named, the token rule off 127.0.0.1, URLs, key files, RTP detection."""
from __future__ import annotations

import hashlib

import pytest

from app.gcs.config import GcsConfig, GcsConfigError, GcsError, RtpConfig
from app.gcs.rtp import RtpStreamer, parse_gstreamer_support, rtp_pipeline
from app.gcs.signing import load_signing_key
from app.gcs.transport import parse_url


def test_defaults_are_loopback_and_qgc_ports() -> None:
    cfg = GcsConfig.from_dict({})
    assert cfg.web.bind == "127.0.0.1" and cfg.web.token_file is None
    assert cfg.mavlink.gcs_url == "udpout:127.0.0.1:14550"
    assert cfg.mavlink.component_id == 100 and cfg.mavlink.tracking_status_hz == 20.0
    assert cfg.video.rtp.port == 5600


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        ({"web": {"bogus": 1}}, "gcs.web.bogus: unknown key"),
        ({"web": {"port": 70000}}, "gcs.web.port = 70000"),
        ({"mavlink": {"tracking_status_hz": 500}}, "gcs.mavlink.tracking_status_hz = 500"),
        ({"mavlink": {"allowed_gcs_system_ids": [0]}}, "allowed_gcs_system_ids.0 = 0: Input should be greater than or equal to 1 (allowed: >= 1 and <= 255)"),
        ({"mavlink": {"gcs_url": "serial:/dev/ttyUSB0"}}, "udpin:HOST:PORT"),
        ({"mavlink": {"gcs_url": "udpout:127.0.0.1:0"}}, "port 0 out of range"),
        ({"web": {"bind": "not-an-ip"}}, "gcs.web.bind"),
        ({"web": {"bind": "0.0.0.0"}}, "needs web.token_file"),
        ({"web": {"bind": "127.0.0.2"}}, "needs web.token_file"),
        ({"mavlink": {"signing": {"key": "abc"}}}, "gcs.mavlink.signing.key: unknown key"),
        ({"web": {"status_hz": "5"}}, "gcs.web.status_hz = '5': Input should be a valid number (allowed: > 0.0 and <= 30.0)"),
        ({"web": {"public_video": "yes"}}, "gcs.web.public_video = 'yes': Input should be a valid boolean (allowed: true or false)"),
    ],
)
def test_bad_values_name_the_key(data, needle) -> None:
    with pytest.raises(GcsConfigError) as info:
        GcsConfig.from_dict(data)
    assert needle in str(info.value)


def test_other_bind_with_token_file_is_fine(tmp_path) -> None:
    token = tmp_path / "token"
    token.write_text("s3cret-token\n")
    cfg = GcsConfig.from_dict({"web": {"bind": "0.0.0.0", "token_file": str(token)}})
    assert cfg.web.needs_token


def test_parse_url_forms() -> None:
    assert parse_url("udpin:0.0.0.0:14560").port == 14560
    assert parse_url("tcp:127.0.0.1:5760").scheme == "tcp"
    with pytest.raises(GcsConfigError):
        parse_url("udp:127.0.0.1")


def test_signing_key_formats(tmp_path) -> None:
    raw = tmp_path / "raw.key"
    raw.write_bytes(bytes([10] * 32))  # contains newlines: must be taken as 32 raw bytes
    assert load_signing_key(raw) == bytes([10] * 32)
    hexkey = tmp_path / "hex.key"
    hexkey.write_text("ab" * 32 + "\n")
    assert load_signing_key(hexkey) == bytes([0xAB] * 32)
    phrase = tmp_path / "phrase.key"
    phrase.write_text("correct horse battery staple\n")
    assert load_signing_key(phrase) == hashlib.sha256(b"correct horse battery staple").digest()
    empty = tmp_path / "empty.key"
    empty.write_text("\n")
    with pytest.raises(GcsError, match="empty"):
        load_signing_key(empty)


OPENCV_NO_GST = """
  Video I/O:
    FFMPEG:                      YES
      avcodec:                   YES (59.37.100)
    GStreamer:                   NO
    v4l/v4l2:                    YES (linux/videodev2.h)
"""
OPENCV_GST = OPENCV_NO_GST.replace("GStreamer:                   NO", "GStreamer:                   YES (1.22.0)")


def test_gstreamer_detection_from_build_information() -> None:
    no = parse_gstreamer_support(OPENCV_NO_GST)
    assert not no.available and "no GStreamer" in no.reason
    yes = parse_gstreamer_support(OPENCV_GST)
    assert yes.available and "1.22.0" in yes.reason
    assert not parse_gstreamer_support("General configuration for OpenCV\n").available


def test_this_opencv_is_detected_consistently() -> None:
    import cv2

    from app.gcs.rtp import gstreamer_support

    assert gstreamer_support().available == ("GStreamer:                   YES" in cv2.getBuildInformation()
                                             or parse_gstreamer_support(cv2.getBuildInformation()).available)


def test_rtp_without_gstreamer_refuses_with_the_reason() -> None:
    streamer = RtpStreamer(RtpConfig(enabled=True), lambda: None, support=lambda: parse_gstreamer_support(OPENCV_NO_GST))
    with pytest.raises(GcsError, match="no GStreamer"):
        streamer.start()


def test_rtp_with_gstreamer_pushes_frames_to_the_writer() -> None:
    import numpy as np

    class FakeWriter:
        def __init__(self, width_px: int, height_px: int) -> None:
            self.size = (width_px, height_px)
            self.frames = 0

        def write(self, frame) -> None:
            self.frames += 1

    writers: list[FakeWriter] = []

    def factory(w: int, h: int) -> FakeWriter:
        writers.append(FakeWriter(w, h))
        return writers[-1]

    frame = np.zeros((90, 160, 3), np.uint8)
    streamer = RtpStreamer(RtpConfig(enabled=True, fps=100.0), lambda: frame,
                           support=lambda: parse_gstreamer_support(OPENCV_GST), writer_factory=factory)
    streamer.start()
    import time

    deadline = time.monotonic() + 3.0
    while streamer.frames_sent < 3 and time.monotonic() < deadline:
        time.sleep(0.01)
    streamer.stop()
    assert writers and writers[0].size == (160, 90) and writers[0].frames >= 3
    assert "udpsink host=127.0.0.1 port=5600" in rtp_pipeline("127.0.0.1", 5600, 2000)
    assert "rtph264pay" in rtp_pipeline("127.0.0.1", 5600, 2000)
