"""The summary's orbit figures from flight-log records: radius error after the entry, centring, measured rate."""
from __future__ import annotations

import math

import pytest

from app.summary import ORBIT_ENTRY_S, orbit_figures, summarize, summary_table


def _frame(t: float, radius_m: float, rate_deg_s: float, mode: str = "orbit", centred: bool = True) -> dict:
    az = math.radians(rate_deg_s * t)  # the vehicle's azimuth around the target at the origin (+ clockwise)
    box = [140, 70, 40, 40] if centred else [10, 10, 40, 40]  # 320x180 frame
    return {"type": "frame", "t_s": t, "state": "FOLLOWING", "follow_mode": mode, "width_px": 320, "height_px": 180,
            "truth_box": box, "truth_range_m": radius_m, "desired_range_m": 15.0, "truth_target_ne_m": [0.0, 0.0],
            "vehicle": {"ned_m": [radius_m * math.cos(az), radius_m * math.sin(az), -10.0]}}


@pytest.mark.parametrize(("radius_m", "rate_deg_s", "err"), [(15.0, 10.0, 0.0), (16.5, -8.0, 0.1)])
def test_a_steady_circle_gives_its_radius_error_and_rate(radius_m: float, rate_deg_s: float, err: float) -> None:
    frames = [_frame(0.1 * k, 30.0 if 0.1 * k < ORBIT_ENTRY_S else radius_m, rate_deg_s) for k in range(500)]
    fig = orbit_figures(frames)
    assert fig["orbit_radius_err_frac"] == pytest.approx(err) and fig["orbit_radius_err_frac_max"] == pytest.approx(err)
    assert fig["orbit_rate_deg_s"] == pytest.approx(rate_deg_s, rel=1e-6)
    assert fig["orbit_turned_deg"] == pytest.approx(rate_deg_s * (49.9 - ORBIT_ENTRY_S), rel=1e-3)
    assert fig["orbit_center_within_15pct_frac"] == 1.0 and fig["orbit_frames"] == 400


def test_the_orbit_figures_end_at_a_return_to_follow_and_count_off_centre_frames() -> None:
    frames = [_frame(0.1 * k, 15.0, 10.0, centred=k % 4 != 0) for k in range(200)]
    frames += [_frame(20.0 + 0.1 * k, 40.0, 10.0, mode="follow") for k in range(50)]
    fig = orbit_figures(frames)
    assert fig["orbit_frames"] == 100 and fig["orbit_center_within_15pct_frac"] == pytest.approx(0.75)
    assert fig["orbit_radius_err_frac_max"] == 0.0


def test_a_follow_run_has_no_orbit_figures_and_an_orbit_run_prints_them() -> None:
    assert orbit_figures([_frame(0.1 * k, 15.0, 10.0, mode="follow") for k in range(50)]) == {}
    summary = summarize([_frame(0.1 * k, 15.0, 10.0) for k in range(200)])
    assert "orbit_radius_err_frac" in "\n".join(summary_table(summary))
