"""A new operator's first hour (issue 26), the station-file side: check-config's verdict on stdout with what it did
not check, the field stations passing as shipped (NanoTrack v2 in the package), a folder named like a station not
shadowing it, unknown names listing the known ones, YAML errors naming the file, quoted numbers named as text."""
from __future__ import annotations

from pathlib import Path

import pytest

from app.check_config import check_main
from app.config import StationConfigError, load, resolve_station, validate_dict


def test_field_stations_pass_check_config_as_shipped_and_name_what_was_not_checked(capsys, monkeypatch) -> None:
    monkeypatch.delenv("FOLLOWME_NANO_MODEL", raising=False)
    assert check_main(["field_px4", "field_ardupilot"]) == 0
    captured = capsys.readouterr()
    assert captured.out.count(": OK") == 2 and "INVALID" not in captured.out
    assert "source.uri = '0' (camera): not opened here" in captured.out
    assert "/dev/ttyAMA0" in captured.out and "/dev/ttyUSB0" in captured.out
    assert "OK" not in captured.err  # the verdict is the command's output, not a diagnostic


def test_check_config_takes_nano_model_and_reports_a_bad_folder(tmp_path: Path, capsys) -> None:
    assert check_main(["field_px4", "--nano-model", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert "INVALID" in out and "nanotrack_backbone_sim.onnx" in out and "--nano-model DIR" in out


def test_a_folder_named_like_a_station_does_not_shadow_it(tmp_path: Path, monkeypatch, capsys) -> None:
    (tmp_path / "demo").mkdir()  # what `followme demo --out demo` leaves
    monkeypatch.chdir(tmp_path)
    path, origin = resolve_station("demo")
    assert path.is_file() and path.name == "demo.yaml" and origin != "as given"
    assert check_main(["demo", "--no-tracker"]) == 0
    assert "Is a directory" not in capsys.readouterr().out


def test_an_unknown_station_name_lists_the_known_ones(tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    assert check_main(["px4_stil"]) == 1
    out = capsys.readouterr().out
    assert "known station names" in out and "px4_sitl" in out and "field_ardupilot" in out


def test_yaml_errors_name_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("link: [1\n")
    with pytest.raises(StationConfigError) as info:
        load(bad)
    text = "\n".join(info.value.problems)
    assert str(bad) in text and "<unicode string>" not in text


def test_a_quoted_number_is_named_as_text_in_every_section() -> None:
    for data, key in (({"control": {"follow": {"follow_distance_m": "20"}}}, "follow_distance_m"),
                      ({"link": {"setpoint_rate_hz": "20"}}, "setpoint_rate_hz")):
        with pytest.raises(StationConfigError) as info:
            validate_dict(data)
        text = "\n".join(info.value.problems)
        assert key in text and "out of range" not in text and "number" in text


def test_the_installed_copy_is_not_called_the_checkout(monkeypatch, tmp_path: Path) -> None:
    from app import config as station

    monkeypatch.chdir(tmp_path)
    packaged = station.config_dir()
    monkeypatch.setattr(station, "config_dir", lambda: packaged)
    monkeypatch.setattr(station, "packaged_config_dir", lambda: packaged)
    assert resolve_station("demo")[1] == "packaged copy"


def test_a_plain_install_carries_nanotrack_v2_and_its_licence() -> None:
    import fnmatch

    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    root = Path(__file__).resolve().parents[2]
    data = tomllib.loads((root / "pyproject.toml").read_text(encoding="utf-8"))
    patterns = data["tool"]["setuptools"]["package-data"]["tracker"]
    shipped = sorted(p.relative_to(root / "tracker").as_posix()
                     for p in (root / "tracker" / "weights" / "nanotrack_v2").iterdir())
    assert shipped == ["weights/nanotrack_v2/LICENSE", "weights/nanotrack_v2/NOTICE.md",
                       "weights/nanotrack_v2/nanotrack_backbone_sim.onnx",
                       "weights/nanotrack_v2/nanotrack_head_sim.onnx"]
    for name in shipped:
        assert any(fnmatch.fnmatch(name, pattern) for pattern in patterns), name
    size = sum((root / "tracker" / name).stat().st_size for name in shipped if name.endswith(".onnx"))
    assert size < 2_000_000  # the ONNX pair only, 1.8 MB (no .pth, no data)
