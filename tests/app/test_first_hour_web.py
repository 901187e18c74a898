"""A new operator's first hour (issue 26), the web page: a favicon (no 404), refusals in plain words (not
"start_follow: ..."), the status panel's flight figures (ground speed, distance from home, geofence margin, the
command in force), a connection badge that does not flicker "reconnecting" while status flows, and (issue 27) a
banner while the target outruns the vehicle."""
from __future__ import annotations

import json
import math
import shutil
import subprocess
from pathlib import Path
from types import SimpleNamespace

import pytest

from app.errors import OperatorRefused
from app.gcs import start_ground_station
from app.gcs.web import plain_error
from app.operator import flight_figures
from tests.app.gcs_fakes import FakeControl
from tests.app.test_gcs_web import _cfg, _request

STATIC = Path(__file__).resolve().parents[2] / "app" / "gcs" / "static"


@pytest.fixture
def local():
    control = FakeControl()
    gcs = start_ground_station(control, _cfg())
    yield control, gcs
    gcs.stop()


def test_the_favicon_is_served_without_a_token(local) -> None:
    _, gcs = local
    code, body, headers = _request(gcs, "GET", "/favicon.ico")
    content_type = {k.lower(): v for k, v in headers.items()}["content-type"]
    assert code == 200 and content_type.startswith("image/svg+xml") and b"<svg" in body
    assert 'rel="icon"' in (STATIC / "index.html").read_text(encoding="utf-8")


@pytest.mark.parametrize(("raw", "plain"), [
    ("start_follow: no target locked (state AWAITING_TARGET)", "No target locked (state AWAITING_TARGET)"),
    ("select_target: not connected to the vehicle yet", "Not connected to the vehicle yet"),
    ("reacquire: no re-acquisition candidate is waiting", "No re-acquisition candidate is waiting"),
    ("Follow refused: the tracker's confidence 0.08 is below", "Follow refused: the tracker's confidence 0.08 is below"),
])
def test_refusals_read_as_words(raw: str, plain: str) -> None:
    assert plain_error(raw) == plain


def test_a_refused_follow_answers_in_plain_words(local) -> None:
    control, gcs = local

    def refuse() -> None:
        raise OperatorRefused("start_follow: no target locked (state AWAITING_TARGET); select one first")

    control.start_follow = refuse  # type: ignore[method-assign]
    code, data, _ = _request(gcs, "POST", "/api/follow", {})
    assert code == 400 and data["error"].startswith("No target locked")


def test_the_panel_gets_ground_speed_home_distance_geofence_margin_and_the_command() -> None:
    vehicle = SimpleNamespace(ned_velocity_m_s=(3.0, 4.0, 0.0), ned_position_m=(30.0, 40.0, -10.0))
    cmd = {"forward_m_s": 2.0, "right_m_s": 0.0, "down_m_s": 0.0, "yawspeed_deg_s": 5.0}
    f = flight_figures(vehicle, 100.0, cmd)
    assert f["ground_speed_m_s"] == pytest.approx(5.0) and f["home_distance_m"] == pytest.approx(50.0)
    assert f["geofence_margin_m"] == pytest.approx(50.0) and f["command"] == cmd
    unknown = flight_figures(SimpleNamespace(ned_velocity_m_s=(math.nan,) * 3, ned_position_m=(math.nan,) * 3),
                             None, None)
    assert unknown == {"ground_speed_m_s": None, "home_distance_m": None, "geofence_radius_m": None,
                       "geofence_margin_m": None, "command": None}
    page = (STATIC / "index.html").read_text(encoding="utf-8")
    for cell in ("st-speed", "st-home", "st-fence", "st-command"):
        assert f'id="{cell}"' in page


def test_the_pipeline_status_carries_the_flight_figures(tmp_path: Path) -> None:
    from app.pipeline import Pipeline
    from tests.app.test_app_pipeline import BoxTracker, FakeLink, _config

    pipe = Pipeline(_config(), link=FakeLink(), source=None, tracker=BoxTracker(), out_dir=tmp_path)
    flight = pipe.status().extra["flight"]
    assert set(flight) == {"ground_speed_m_s", "home_distance_m", "geofence_radius_m", "geofence_margin_m", "command"}
    assert flight["command"] is None  # nothing flown before follow
    pipe.flog.close()


def test_the_badge_says_reconnecting_only_when_status_stops() -> None:
    script = (STATIC / "app.js").read_text(encoding="utf-8")
    check = script[script.index("async function checkStatus"):script.index("function watchStale")]
    assert "reconnecting" not in check  # a poll that returns status no longer flips the badge
    assert "STALE_MS" in script and "watchStale();" in script


def _js_function(script: str, name: str) -> str:
    start = script.index(f"function {name}(")
    depth, i = 0, script.index("{", start)
    while True:
        depth += {"{": 1, "}": -1}.get(script[i], 0)
        if depth == 0:
            return script[start:i + 1]
        i += 1


@pytest.mark.parametrize(("outrun", "shown", "text"), [
    ({"active": True, "text": "target outruns the vehicle: 31 m away at full forward speed (target 7.5 m/s)",
      "episodes": 1}, True, "target outruns the vehicle: 31 m away at full forward speed (target 7.5 m/s)"),
    ({"active": False, "text": "", "episodes": 1}, False, "The target outruns the vehicle."),
    (None, False, "The target outruns the vehicle."),
])
def test_the_page_shows_the_outrun_banner_while_the_episode_lasts(outrun, shown, text) -> None:
    # issue 27: the operator is told on the web page, not only in /api/status
    page = (STATIC / "index.html").read_text(encoding="utf-8")
    assert 'id="outrun-banner" class="banner" role="alert" hidden' in page and 'id="outrun-text"' in page
    script = (STATIC / "app.js").read_text(encoding="utf-8")
    assert "showOutrun(s);" in script[script.index("function showStatus"):script.index("function showCandidate")]
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed: the banner's script is checked only by the text above")
    extra = {} if outrun is None else {"outrun": outrun}
    js = ("const els = {'outrun-banner': {hidden: true}, 'outrun-text': {textContent: 'The target outruns the vehicle.'}};"
          "const $ = (id) => els[id];" + _js_function(script, "showOutrun")
          + f"showOutrun({json.dumps({'extra': extra})});"
          "console.log(JSON.stringify([!els['outrun-banner'].hidden, els['outrun-text'].textContent]));")
    out = subprocess.run([node, "-e", js], capture_output=True, text=True, timeout=30, check=True).stdout
    assert json.loads(out) == [shown, text]


def test_the_pipeline_status_carries_the_outrun_state(tmp_path: Path) -> None:
    from app.pipeline import Pipeline
    from tests.app.test_app_pipeline import BoxTracker, FakeLink, _config

    pipe = Pipeline(_config(), link=FakeLink(), source=None, tracker=BoxTracker(), out_dir=tmp_path)
    assert pipe.status().extra["outrun"] == {"active": False, "text": "", "episodes": 0}
    pipe.flog.close()
