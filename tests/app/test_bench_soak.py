"""`followme bench soak`: a few seconds of the closed loop give the documented structure (no timings asserted)."""
from __future__ import annotations

import json

import pytest

from app import cli
from app.bench.soak import growth, open_fds, rss_kb

SAMPLE_KEYS = {"t_s", "window_s", "rss_kb", "fds", "render_process_rss_kb", "state", "frames", "latency_ms_p50",
               "latency_ms_p95", "latency_ms_p99", "frames_dropped", "frames_dropped_total", "setpoint_hz",
               "setpoint_jitter_ms_p99", "log_bytes", "log_mb_per_hour"}


def test_proc_readers() -> None:
    assert rss_kb() is None or rss_kb() > 0
    assert open_fds() is None or open_fds() > 0
    assert growth([]) == {"rss_growth_pct": None, "fd_growth": None, "samples": 0}
    g = growth([{"rss_kb": 100, "fds": 10}, {"rss_kb": 110, "fds": 12}])
    assert g["rss_growth_pct"] == pytest.approx(10.0) and g["fd_growth"] == 2


@pytest.mark.timeout(300)
def test_soak_json_structure(capsys: pytest.CaptureFixture[str]) -> None:
    code = cli.main(["bench", "soak", "--minutes", "0.1", "--interval-s", "2", "--tracker", "oracle", "--json"])
    assert code == 0
    out = capsys.readouterr().out
    res = json.loads(out[out.index("{"):])
    assert res["minutes"] == 0.1 and res["tracker"] == "oracle"
    assert len(res["samples"]) >= 2
    for row in res["samples"]:
        assert SAMPLE_KEYS <= set(row)
    assert {"rss_growth_pct", "fd_growth", "samples"} <= set(res["end"])
    assert res["summary"]["error"] is None and res["summary"]["frames"] > 0
    assert "latency_ms" in res["timing"]


@pytest.mark.timeout(300)
def test_soak_prints_a_line_per_sample_and_the_end(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["bench", "soak", "--minutes", "0.05", "--interval-s", "1.5", "--tracker", "oracle"]) == 0
    out = capsys.readouterr().out
    assert out.count(" rss ") >= 1 and "fds" in out and "MB/h" in out
    assert "soak end: RSS growth after the first sample" in out and "fd growth" in out


def test_override_json_merges_section_by_section() -> None:
    from app.bench.world import merge_overrides

    base = {"recording": {"video": False}, "tracker": {"name": "oracle"}}
    out = merge_overrides(base, '{"tracker": {"precision": "fp32"}, "link": {"setpoint_rate_hz": 30}}')
    assert out == {"recording": {"video": False}, "tracker": {"name": "oracle", "precision": "fp32"},
                   "link": {"setpoint_rate_hz": 30}}
    assert base["tracker"] == {"name": "oracle"} and merge_overrides(base, None) == base


class _FakeSm:
    def __init__(self, state, reason: str) -> None:
        self.state, self.reason = state, reason


class _FakePipe:
    """What the soak's operator reads and calls; select_target moves to TRACKING as the tracking thread would."""

    def __init__(self, state, reason: str) -> None:
        from flight.control.types import CameraModel

        self.sm = _FakeSm(state, reason)
        self.camera = CameraModel(width_px=640, height_px=360)
        self.selected: list[tuple] = []
        self.started: list[str] = []

    def process_frame(self, frame) -> None:
        pass

    def select_target(self, box_norm) -> None:
        from app.state import AppState

        self.selected.append(box_norm)
        self.sm.state = AppState.TRACKING

    def start_follow(self, reason: str) -> None:
        from app.state import AppState

        self.started.append(reason)
        self.sm.state = AppState.FOLLOWING


@pytest.mark.parametrize(("reason", "box", "reselects"), [
    ("target lost for 10.0 s: hold", [64.0, 36.0, 32.0, 18.0], 1),  # lost for good, target in view: select again
    ("target lost for 10.0 s: hold", [-5.0, 36.0, 32.0, 18.0], 0),  # not wholly in view: wait
    ("link lost: no HEARTBEAT for 1.5 s", [64.0, 36.0, 32.0, 18.0], 0),  # never undo a link-loss hold
    ("video stalled 3.0 s: hold", [64.0, 36.0, 32.0, 18.0], 0),
])
def test_soak_operator_reselects_only_a_target_lost_for_good(reason: str, box: list, reselects: int) -> None:
    import time
    from types import SimpleNamespace

    from app.bench.soak import Reselector
    from app.state import AppState

    pipe = _FakePipe(AppState.HOLDING, reason)
    op = Reselector(pipe, period_s=0.01)
    pipe.process_frame(SimpleNamespace(truth={"box": box}))  # the wrapped method remembers the truth
    op.start()
    time.sleep(0.3)
    op.stop()
    assert op.count == reselects and len(pipe.started) == reselects
    if reselects:
        assert pipe.selected[0] == pytest.approx((0.1, 0.1, 0.05, 0.05))
