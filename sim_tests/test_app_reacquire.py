"""Re-acquisition in the closed loop (issue 17 part 1): the synthetic world, the simulated PX4 over MAVLink, the
whole pipeline with the default SGDViT tracker (the oracle cannot lose a target), seeded episodes from
app/bench/reacquire.py (the target hidden 4 s into the follow), every setpoint the autopilot received and every
command logged checked against the limits.

(a) auto, occluder: re-acquired within 2 s of being visible again, following resumes;
(b) confirm, after the lost-target hold: the candidate waits; accepted over the web API -> following resumes
    through start_follow; rejected -> the vehicle stays holding;
(c) auto, a same-kind twin parked beside the target during the loss: never followed (the hop detector and the
    look-alike the search avoids, app/pipeline/reacquire.py);
(d) off, after the lost-target hold: logged only, nothing re-engages.
"""
from __future__ import annotations

import http.client
import json
from pathlib import Path
from typing import Any

import pytest

from app.bench.reacquire import FOLLOW_S, analyse, episode_overrides
from app.gcs import GcsConfig, start_ground_station
from sim_tests.app_scenarios import (
    ScenarioResult,
    command_violations,
    run_scenario,
    setpoint_violations,
    station,
)

# The whole pipeline with SGDViT and its search is CPU-bound: at half speed the tracker has twice the wall time per
# simulated frame, so the figures (all in mission time) do not depend on what else the test run puts on the cores;
# and these five share one xdist worker (--dist loadgroup), one at a time.
SPEEDUP = 0.5
pytestmark = pytest.mark.xdist_group("sgdvit_closed_loop")
BASE = {"tracker": {"name": "sgdvit"}, "camera": {"width_px": 640, "height_px": 360}}
HOLD_FIRST = {"lost_action_s": 2.0}  # the lost-target hold comes before the target is back


def _overrides(seed: int, kind: str, lost: dict[str, Any]) -> dict[str, Any]:
    ov = episode_overrides(seed, kind)
    ov["world"]["distractors"] = 2
    return {**BASE, **ov, "control": {"follow": {"lost": lost}}}


def _run(tmp_path: Path, overrides: dict, script=None) -> ScenarioResult:
    res = run_scenario(tmp_path, seconds=FOLLOW_S, overrides=overrides, script=script, speedup=SPEEDUP)
    assert res.error is None, res.error
    config = station(overrides)
    assert not setpoint_violations(res.sim, config)
    assert not command_violations(res.records, config)
    return res


def _decisions(res: ScenarioResult) -> list[dict]:
    return [r for r in res.records if r.get("event") == "reacquire_decision"]


def _after_lost_hold(res: ScenarioResult) -> list[tuple[str, str]]:
    states = res.states()
    i = next(i for i, (to, why) in enumerate(states) if to == "HOLDING" and why.startswith("target lost"))
    return states[i + 1:]


@pytest.mark.slow
def test_auto_reacquires_after_an_occluder_and_follows_on(tmp_path: Path) -> None:
    res = _run(tmp_path, _overrides(0, "occluder", {"reacquire": "auto"}))
    fig = analyse(res.records)
    print(fig, res.summary["reacquire"])
    assert fig["lost_s"] is not None and fig["reacquired"], fig
    assert not fig["wrong"]
    assert res.summary["reacquire"]["policy"] == "auto"
    assert res.state_names()[-1] == "HOLDING" and "FOLLOWING" in res.state_names()  # ended by the run's hold


def _web_decider(accept: bool):
    """A scenario script: when a candidate waits, POST /api/reacquire through a real web server on the pipeline."""
    def script(pipe: Any, _session: Any, _t: float, events: dict) -> None:
        if "gcs" not in events:
            events["gcs"] = start_ground_station(pipe, GcsConfig.from_dict({"mavlink": {"enabled": False},
                                                                            "web": {"port": 0}}))
        if events.get("answered") or not (pipe.status().extra["reacquire"] or {}).get("candidate"):
            return
        gcs = events["gcs"]
        conn = http.client.HTTPConnection("127.0.0.1", gcs.web_port, timeout=5)
        conn.request("POST", "/api/reacquire", body=json.dumps({"accept": accept}),
                     headers={"Content-Type": "application/json"})
        resp = conn.getresponse()
        events["answered"] = (resp.status, json.loads(resp.read()))
        conn.close()
    return script


@pytest.mark.slow
@pytest.mark.parametrize("accept", [True, False])
def test_confirm_waits_for_the_operator_on_the_web_page(tmp_path: Path, accept: bool) -> None:
    events: dict = {}
    script = _web_decider(accept)

    def recording(pipe, session, t, ev):
        script(pipe, session, t, ev)
        events.update(ev)

    try:
        res = _run(tmp_path, _overrides(0, "occluder", {"reacquire": "confirm", **HOLD_FIRST}), recording)
    finally:
        if "gcs" in events:
            events["gcs"].stop()
    assert res.events.get("answered", (None,))[0] == 200, res.events
    decisions = [d for d in _decisions(res) if d["by"] != "grace"]  # a momentary loss is not asked about
    assert decisions and decisions[0]["by"] == "web", decisions
    after = _after_lost_hold(res)
    if accept:
        assert decisions[0]["decision"] == "accepted"
        assert ("FOLLOWING", "target re-acquired") in after, after  # re-engaged through start_follow
        assert analyse(res.records)["reacquired_s"] is not None
    else:
        assert decisions[0]["decision"] == "rejected"
        assert "FOLLOWING" not in [to for to, _ in after], after


@pytest.mark.slow
def test_a_same_kind_twin_during_the_loss_is_not_taken(tmp_path: Path) -> None:
    res = _run(tmp_path, _overrides(0, "distractor", {"reacquire": "auto"}))
    fig = analyse(res.records)
    print(fig, res.summary["reacquire"])
    assert any(f.get("truth_twin_boxes") for f in res.frames())  # the twin was in view
    # the hop onto it is caught at once, a slide onto it after a take that the target hid again right after (2 of 2
    # loaded CI runs before the resume was checked) ends the resume, and the search avoids it
    assert not fig["wrong"], fig


@pytest.mark.slow
def test_off_logs_only_and_nothing_re_engages(tmp_path: Path) -> None:
    res = _run(tmp_path, _overrides(0, "occluder", {"reacquire": "off", **HOLD_FIRST}))
    assert "FOLLOWING" not in [to for to, _ in _after_lost_hold(res)]
    assert all(d["decision"] == "logged" for d in _decisions(res))
    assert res.summary["reacquire"]["accepted"] == 0
