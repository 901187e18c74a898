"""Every command the README shows works as written: each `followme ...` command in it exists and takes the
options shown; the cheap ones run for real; the simulated PX4's default pairs with config/px4_sitl.yaml the
way PX4 SITL does; a sequence folder replays with its own start box and ground truth."""
from __future__ import annotations

import json
import re
import socket
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from app import cli
from app.config import config_dir, load

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def _readme_commands() -> list[str]:
    """Every `followme ...` in backticks in the README (the command table and the prose)."""
    found = re.findall(r"`(followme [^`]+)`", README)
    return sorted({c.replace("\\|", "|") for c in found})


def _invocations(command: str) -> list[list[str]]:
    """The subcommand words of a README command: `bench model|tracker|...` stands for each benchmark."""
    words = command.split()[1:]
    if not words:
        return []
    if words[0] == "bench":
        if len(words) < 2 or words[1].startswith("-") or words[1].isupper():
            return [["bench", name] for name in cli.BENCHES]
        return [["bench", name] for name in words[1].split("|")]
    return [[words[0]]]


def test_the_readme_names_commands() -> None:
    commands = _readme_commands()
    assert len(commands) >= 15, commands
    assert any(c.startswith("followme demo --tracker nano") for c in commands)


@pytest.mark.parametrize("command", _readme_commands())
def test_readme_command_exists_with_its_options(command: str, capsys) -> None:
    options = set(re.findall(r"(?<![\w-])(--[a-z][a-z0-9-]*)", command))
    for words in _invocations(command):
        assert words[0] in cli.COMMANDS or words[0] == "bench", f"{command}: no such command {words[0]}"
        with pytest.raises(SystemExit) as info:
            cli.main([*words, "--help"])
        assert info.value.code == 0, command
        help_text = capsys.readouterr().out
        for option in options:
            assert option in help_text, f"README shows {option} for `{' '.join(words)}`; its --help has no such option"


def test_check_config_on_every_station_file(capsys) -> None:
    names = sorted(p.stem for p in config_dir().glob("*.yaml"))  # replay too: it names no footage of ../shared
    assert cli.main(["check-config", "--no-tracker", *names]) == 0, capsys.readouterr().out
    assert cli.main(["check-config", "demo"]) == 0  # with the shipped weights loading
    out = capsys.readouterr().out
    assert out.count(": OK") == len(names) + 1


def test_sim_autopilot_runs_standalone(capsys) -> None:
    # an ephemeral port here (tests never use the fixed SITL ports)
    assert cli.main(["sim-autopilot", "--autopilot", "ardupilot", "--listen", "tcp:127.0.0.1:0",
                     "--duration-s", "1", "--status-every-s", "0"]) == 0
    assert "simulated ardupilot listening on tcp:127.0.0.1:" in capsys.readouterr().out


# --- case 6: the simulated PX4 pairs with config/px4_sitl.yaml like PX4 SITL does --------------------------
def test_sim_px4_default_sends_where_the_px4_sitl_station_listens() -> None:
    from flight.link.endpoint import parse_url
    from flight.sim.cli import build_parser, config_from_args

    config = config_from_args(build_parser().parse_args(["--autopilot", "px4"]))
    station = load(config_dir() / "px4_sitl.yaml")
    endpoint = parse_url(station.link.url)
    assert endpoint.kind == "udpin"  # the station listens, as MAVSDK does for PX4 SITL's offboard link
    assert f"udp:127.0.0.1:{endpoint.port}" in config.gcs_out  # and the simulated PX4 sends there
    assert "udp:127.0.0.1:14550" in config.gcs_out  # and to QGroundControl
    assert all(not a.endswith(f":{endpoint.port}") for a in config.listen)  # it does not take the station's port
    # the explicit listen form stays available
    listen = config_from_args(build_parser().parse_args(["--autopilot", "px4", "--listen", "udp:127.0.0.1:0"]))
    assert listen.listen == ("udp:127.0.0.1:0",) and listen.gcs_out == ()


@pytest.mark.slow
def test_sim_px4_sending_to_a_listening_mavsdk_link_flies() -> None:
    """The same pairing on an ephemeral port: the sim sends from its own port, the link listens (udpin)."""
    import flight
    from flight.sim.autopilot import SimAutopilot, SimConfig

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with SimAutopilot(SimConfig(autopilot="px4", listen=["udp:127.0.0.1:0"], gcs_out=[f"udp:127.0.0.1:{port}"],
                                speedup=4.0, boot_delay_s=0.2, ekf_gps_delay_s=0.5)) as sim, \
            flight.connect(f"udpin://127.0.0.1:{port}", autopilot="px4", backend="mavsdk") as link:
        link.wait_ready(timeout_s=30)
        link.arm_and_takeoff(3.0, timeout_s=60)
        assert sim.truth().armed and sim.truth().in_air


# --- case 10: a sequence folder replays with its start box and ground truth ----------------------------------
@pytest.mark.slow
def test_replay_a_sequence_folder(tmp_path: Path, capsys) -> None:
    seq = tmp_path / "seq"
    (seq / "img").mkdir(parents=True)
    lines = []
    for i in range(30):
        img = np.full((180, 320, 3), 90, np.uint8)
        x = 140 + i
        cv2.rectangle(img, (x, 70), (x + 30, 110), (20, 40, 230), -1)
        cv2.imwrite(str(seq / "img" / f"{i + 1:06d}.jpg"), img)
        lines.append(f"{x},70,31,41")
    (seq / "groundtruth_rect.txt").write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    assert cli.main(["replay", str(seq), "--tracker", "mil", "--speedup", "2", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    # the folder's ground truth is read and scored (MIL at 2x pace on 2 loaded cores scored 0.19-0.6)
    assert summary["frames"] == 30 and summary["success_auc"] is not None and summary["success_auc"] > 0.1
    assert summary["end_reason"] == "video source ended"
    printed = capsys.readouterr().out
    assert "end_reason                 video source ended" in printed
    resolved = yaml.safe_load((out / "config.yaml").read_text())
    assert resolved["source"]["uri"] == str(seq / "img") and resolved["target"]["box"] == "140,70,31,41"
