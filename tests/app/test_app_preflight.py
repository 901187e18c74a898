"""Fail loud before take-off: the pre-flight check of fly / replay / demo and the vehicle-free checks of
check-config. Each case of issue 13 that fails before anything connects is reproduced here; nothing in this file
connects to a vehicle or starts the simulated autopilot (a run that got that far would time out or fail)."""
from __future__ import annotations

import os
import socket
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from app import cli
from app.check_config import check_main
from app.config import config_dir, resolve_station
from app.ingest import read_groundtruth, resolve_sequence
from app.preflight import Exit, PreflightError, check_box, first_frame, run_preflight
from tracker.types import TrackerError

PX4_SITL = str(config_dir() / "px4_sitl.yaml")


def _images(folder: Path, n: int = 3, size: tuple[int, int] = (64, 48)) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        cv2.imwrite(str(folder / f"{i + 1:06d}.jpg"), np.full((size[1], size[0], 3), 40 * i, np.uint8))
    return folder


def _free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _one_clear_line(err: str, *fragments: str) -> str:
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.startswith("followme ") and "station file" not in line]
    assert len(lines) == 1, err
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    return lines[0]


def _no_run_dir(tmp_path: Path) -> None:
    assert not (tmp_path / "out").exists(), "the run started (an output folder was written) before the failure"


# --- case 1: a configured checkpoint that does not exist is never silently replaced ---------------------------
def test_missing_checkpoint_fails_check_config_fly_and_replay(tmp_path: Path, capsys) -> None:
    station = yaml.safe_load(Path(PX4_SITL).read_text())
    station["tracker"]["checkpoint"] = "/nonexistent/ckpt.safetensors"
    station["source"]["uri"] = str(_images(tmp_path / "imgs"))
    path = tmp_path / "px4_copy.yaml"
    path.write_text(yaml.safe_dump(station))
    assert check_main([str(path)]) == 1
    out = capsys.readouterr().out
    assert "INVALID" in out and "/nonexistent/ckpt.safetensors" in out and "tracker sgdvit" in out

    # fly: refused before it connects (the URL points at a port nothing sends to: connecting would time out)
    url = f"udpin://127.0.0.1:{_free_port()}"
    assert cli.main(["fly", "--config", str(path), "--url", url, "--out", str(tmp_path / "out")]) == Exit.TRACKER
    _one_clear_line(capsys.readouterr().err, "nothing connected", "/nonexistent/ckpt.safetensors", "allowed")
    _no_run_dir(tmp_path)

    # replay: no MIL in its place, a non-zero exit
    imgs = str(tmp_path / "imgs")
    assert cli.main(["replay", imgs, "--box", "10,10,20,20", "--checkpoint", "/nonexistent",
                     "--out", str(tmp_path / "out")]) == Exit.TRACKER
    _one_clear_line(capsys.readouterr().err, "tracker sgdvit", "/nonexistent")
    _no_run_dir(tmp_path)


def test_the_tracker_api_raises_tracker_errors_the_preflight_reports() -> None:
    from app.config import validate_dict
    from app.preflight import build_checked_tracker

    section = validate_dict({"tracker": {"checkpoint": "/nonexistent/x.safetensors"}}).tracker
    with pytest.raises(PreflightError) as info:
        build_checked_tracker(section)
    assert info.value.code == Exit.TRACKER and isinstance(info.value.__context__, TrackerError)


# --- case 3: a corrupt video is found before anything arms ------------------------------------------------
def test_corrupt_video_fails_before_take_off(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "x.mp4"
    bad.write_bytes(np.random.default_rng(0).integers(0, 256, 200_000, dtype=np.uint8).tobytes())
    assert cli.main(["replay", str(bad), "--box", "10,10,50,50", "--tracker", "mil",
                     "--out", str(tmp_path / "out")]) == Exit.SOURCE
    _one_clear_line(capsys.readouterr().err, "x.mp4", "cannot be opened or its first frame does not decode")
    _no_run_dir(tmp_path)
    with pytest.raises(PreflightError) as info:
        first_frame(str(tmp_path / "nothing.mp4"))
    assert info.value.code == Exit.SOURCE and "no such file" in str(info.value)


# --- case 4: a box outside the image ------------------------------------------------------------------------
def test_box_outside_the_image_fails_before_take_off(tmp_path: Path, capsys) -> None:
    imgs = _images(tmp_path / "imgs", size=(640, 360))
    assert cli.main(["replay", str(imgs), "--box", "5000,5000,50,50", "--tracker", "mil",
                     "--out", str(tmp_path / "out")]) == Exit.TARGET_BOX
    _one_clear_line(capsys.readouterr().err, "--box '5000,5000,50,50'", "640x360", "x + w <= 640")
    _no_run_dir(tmp_path)


@pytest.mark.parametrize(("box", "ok"), [("0,0,640,360", True), ("600,300,40,60", True), ("0.5,0.5,0.5,0.5n", True),
                                         ("603,300,40,60", False), ("-5,0,20,20", False),
                                         ("0.6,0.5,0.5,0.5n", False), ("10,10,2,2", False)])
def test_check_box_inside_the_first_frame(box: str, ok: bool) -> None:
    if ok:
        x, y, w, h = check_box(box, (360, 640, 3), 4.0, "--box")
        assert 0 <= x and 0 <= y and x + w <= 640 and y + h <= 360
    else:
        with pytest.raises(PreflightError) as info:
            check_box(box, (360, 640, 3), 4.0, "--box")
        assert info.value.code == Exit.TARGET_BOX


# --- case 5: demo --tracker nano on a fresh clone ------------------------------------------------------------
def test_demo_and_replay_take_nano_model_and_fail_clearly_without_it(tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.delenv("FOLLOWME_NANO_MODEL", raising=False)
    code = cli.main(["demo", "--tracker", "nano", "--nano-model", str(tmp_path / "no_model"),
                     "--out", str(tmp_path / "out")])
    assert code == Exit.TRACKER
    _one_clear_line(capsys.readouterr().err, "tracker nano", "--nano-model DIR")
    _no_run_dir(tmp_path)
    for command in ("demo", "replay"):
        with pytest.raises(SystemExit) as info:
            cli.main([command, "--help"])
        assert info.value.code == 0
        assert "--nano-model" in capsys.readouterr().out


def test_demo_names_its_tracker_and_substitutes_only_the_shipped_weights(monkeypatch) -> None:
    from app.config import validate_dict
    from app.preflight import build_checked_tracker as real
    from app.run import demo

    def broken_shipped_weights(section):
        if section.name == "sgdvit":
            raise PreflightError(Exit.TRACKER, "tracker sgdvit: weights missing")
        return real(section)

    monkeypatch.setattr("app.preflight.build_checked_tracker", broken_shipped_weights)
    monkeypatch.setattr("app.pipeline.nano_model_dir", lambda configured=None: None)
    _, name, why = demo.demo_tracker(validate_dict({"tracker": {"name": "sgdvit"}}).tracker)
    assert name == "mil" and "shipped SGDViT weights do not load" in why
    with pytest.raises(PreflightError):  # a checkpoint the user chose is never replaced, not even in the demo
        demo.demo_tracker(validate_dict({"tracker": {"name": "sgdvit", "checkpoint": "/x.safetensors"}}).tracker)


@pytest.mark.shared
def test_demo_nano_model_option_reaches_the_tracker(shared) -> None:
    from app.config import validate_dict
    from app.run import demo

    nano = shared("models/nanotrack_v2")
    _, name, why = demo.demo_tracker(validate_dict({"tracker": {"name": "nano",
                                                                "nano_model_dir": str(nano)}}).tracker)
    assert name == "nano" and str(nano) in why


# --- case 7: export --onnx without onnx ---------------------------------------------------------------------
def test_export_without_onnx_gives_the_install_hint(tmp_path: Path, capsys, monkeypatch) -> None:
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "onnx" else real(name, *a))
    assert cli.main(["export", "--onnx", str(tmp_path / "m.onnx")]) == 2
    err = capsys.readouterr().err
    assert "needs onnx" in err and "pip install" in err and "[onnx]" in err and "Traceback" not in err
    assert not (tmp_path / "m.onnx").exists()


# --- case 9: a local config wins over the packaged one, and every run says which file ------------------------
def test_local_station_file_wins_and_is_announced(tmp_path: Path, capsys, monkeypatch) -> None:
    (tmp_path / "config").mkdir()
    local = tmp_path / "config" / "demo.yaml"
    local.write_text((config_dir() / "demo.yaml").read_text() + "\nbogus_section: 1\n")
    monkeypatch.chdir(tmp_path)
    path, origin = resolve_station("demo")
    assert path == Path.cwd() / "config" / "demo.yaml" and origin == "local config/"
    assert check_main(["demo", "--no-tracker"]) == 1
    out = capsys.readouterr().out
    assert str(local.resolve()) in out and "bogus_section: unknown key" in out
    # a run names the station file it resolved, before anything else happens
    assert cli.main(["demo", "--out", str(tmp_path / "out")]) == Exit.CONFIG
    err = capsys.readouterr().err
    assert f"followme demo: station file {local.resolve()} (local config/)" in err
    _no_run_dir(tmp_path)


def test_packaged_copy_is_used_when_there_is_no_local_one(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr("app.config.config_dir", lambda: tmp_path / "no_checkout")
    monkeypatch.setattr("app.config.packaged_config_dir", lambda: config_dir())
    path, origin = resolve_station("demo")
    assert origin == "packaged copy" and path.is_file()


# --- case 10: errors are consistent -------------------------------------------------------------------------
def test_sequence_folder_resolves_images_and_ground_truth(tmp_path: Path) -> None:
    seq = tmp_path / "seq"
    _images(seq / "img", n=3, size=(64, 48))
    (seq / "groundtruth_rect.txt").write_text("10,12,20,16\n11\t12\t20\t16\nNaN,NaN,NaN,NaN\n")
    folder, gt = resolve_sequence(str(seq))
    assert folder == seq / "img" and gt == seq / "groundtruth_rect.txt"
    assert resolve_sequence(str(seq / "img")) == (seq / "img", seq / "groundtruth_rect.txt")
    assert read_groundtruth(gt) == [[10, 12, 20, 16], [11, 12, 20, 16], None]
    assert first_frame(str(seq)).shape == (48, 64, 3)


def test_sequence_folder_gives_replay_its_start_box(tmp_path: Path, capsys) -> None:
    seq = tmp_path / "seq"
    _images(seq / "img", n=3, size=(64, 48))
    (seq / "groundtruth_rect.txt").write_text("10,12,20,16\n")
    # past the source and the box (from the ground truth), stopped by the checkpoint: nothing starts
    assert cli.main(["replay", str(seq), "--checkpoint", "/nonexistent", "--out", str(tmp_path / "out")]) == Exit.TRACKER
    err = capsys.readouterr().err
    assert f"sequence: images {seq / 'img'}, ground truth {seq / 'groundtruth_rect.txt'}" in err
    _no_run_dir(tmp_path)


def test_report_of_a_video_is_a_clear_error(tmp_path: Path, capsys) -> None:
    video = tmp_path / "x.mp4"
    video.write_bytes(bytes(range(256)) * 400)
    assert cli.main(["report", str(video)]) == Exit.CONFIG
    _one_clear_line(capsys.readouterr().err, "is not a flight log")


def test_http_url_is_refused_by_check_config_and_fly(tmp_path: Path, capsys) -> None:
    station = tmp_path / "web.yaml"
    station.write_text(yaml.safe_dump({"station": "web", "link": {"url": "http://192.0.2.1/"},
                                       "tracker": {"name": "mil"}}))
    assert check_main([str(station)]) == 1
    out = capsys.readouterr().out
    assert "link.url" in out and "http://192.0.2.1/" in out and "accepted forms" in out
    imgs = _images(tmp_path / "imgs")
    assert cli.main(["fly", "--config", PX4_SITL, "--url", "http://192.0.2.1/", "--source", str(imgs),
                     "--out", str(tmp_path / "out")]) == Exit.CONFIG
    _one_clear_line(capsys.readouterr().err, "--url", "accepted forms")
    _no_run_dir(tmp_path)


def test_box_error_names_the_command_line(tmp_path: Path, capsys) -> None:
    imgs = _images(tmp_path / "imgs")
    assert cli.main(["replay", str(imgs), "--box", "1,2,3", "--out", str(tmp_path / "out")]) == Exit.CONFIG
    line = _one_clear_line(capsys.readouterr().err, "--box", "X,Y,W,H")
    assert ".yaml" not in line


def test_refused_tcp_port_fails_cleanly_with_progress(tmp_path: Path, capsys, caplog) -> None:
    """ArduPilot's TCP port refusing: progress lines while retrying, then one clear line and Exit.LINK."""
    import logging

    port = _free_port(socket.SOCK_STREAM)  # nothing listens there
    station = yaml.safe_load((config_dir() / "ardupilot_sitl.yaml").read_text())
    station["link"]["connect_timeout_s"] = 6.0
    station["tracker"] = {"name": "mil"}
    path = tmp_path / "ap.yaml"
    path.write_text(yaml.safe_dump(station))
    imgs = _images(tmp_path / "imgs")
    with caplog.at_level(logging.WARNING):
        code = cli.main(["fly", "--config", str(path), "--url", f"tcp:127.0.0.1:{port}", "--source", str(imgs)])
    assert code == Exit.LINK
    line = _one_clear_line(capsys.readouterr().err, "cannot reach the vehicle", "refused", f"127.0.0.1:{port}")
    assert "nothing listens there" in line
    progress = [r.getMessage() for r in caplog.records if "waiting for" in r.getMessage()]
    assert progress and "refused" in progress[0] and "of 6 s" in progress[0]


def test_run_preflight_checks_everything_but_the_vehicle(tmp_path: Path) -> None:
    from app.config import load

    imgs = _images(tmp_path / "imgs", size=(320, 180))
    config = load(PX4_SITL, {"source": {"uri": str(imgs)}, "target": {"box": "10,10,40,40"}})
    report = run_preflight(config, allow_sim=False)
    assert report.frame_shape == (180, 320, 3) and report.box_px == (10, 10, 40, 40)
    with pytest.raises(PreflightError) as info:
        run_preflight(load(PX4_SITL, {"link": {"url": "sim"}}), allow_sim=False)
    assert info.value.code == Exit.CONFIG


def test_exit_codes_are_distinct_and_documented() -> None:
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    codes = [int(c) for c in Exit]
    assert len(set(codes)) == len(codes)
    for code in Exit:
        assert f"| {int(code)} |" in readme, f"exit code {int(code)} ({code.name}) is not in the README"
    assert os.EX_OK == Exit.OK
