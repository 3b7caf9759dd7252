"""The command line: stable interfaces that outside checks rely on."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import mujoco
import pytest

from ulc_teleop.cli import main


def run_cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ulc_teleop.cli", *args], capture_output=True, text=True, timeout=timeout)


def test_headless_sim_walks_from_bus_commands_and_prints_status_each_second():
    result = run_cli("sim", "--headless", "--seconds", "6")
    assert result.returncode == 0, result.stderr
    lines = [line for line in result.stdout.splitlines() if line.startswith("t=")]
    assert len(lines) == 6
    last = re.search(r"base_height=([\d.]+)m\s+x=([+-][\d.]+)m", lines[-1])
    assert float(last.group(1)) > 0.65  # standing
    assert float(last.group(2)) > 0.5  # the script walks forward from t = 2 s
    assert "rtf=" in lines[0]


def test_model_export_writes_plain_loadable_files(tmp_path):
    assert main(["model", "export", str(tmp_path)]) == 0
    model = mujoco.MjModel.from_xml_path(str(tmp_path / "g1.xml"))
    assert model.nu == 29
    assert (tmp_path / "g1.urdf").read_text().startswith("<?xml")


def test_real_without_a_robot_says_what_is_missing_and_exits_1(capsys):
    domain = str(200 + os.getpid() % 30)  # apart from another test run's
    assert main(["real", "--interface", "lo", "--domain", domain, "--headless"]) == 1
    assert "no rt/lowstate within" in capsys.readouterr().err


def test_real_with_a_head_camera_that_is_not_there_exits_1_before_touching_the_robot(capsys, tmp_path):
    missing = str(tmp_path / "video9")
    assert main(["real", "--interface", "lo", "--headless", "--camera", missing]) == 1
    assert f"cannot open {missing!r}" in capsys.readouterr().err
    assert main(["real", "--interface", "lo", "--headless", "--camera-right", missing]) == 1
    assert "--camera-right needs --camera" in capsys.readouterr().err


def test_episode_control_from_the_shell_reaches_the_bus():
    from ulc_teleop.transport.bus import Bus, free_local_endpoint

    endpoint = free_local_endpoint()
    with Bus(listen=[endpoint]) as bus:
        received = bus.latest("episode")
        result = run_cli("episode", "start", "--task", "wave", "--connect", endpoint, "--settle", "1.0")
        assert result.returncode == 0, result.stderr
        message = received.wait(5.0)
    assert message is not None and message.action == "start" and message.task == "wave"


def test_options_that_mean_nothing_headless_are_refused(capsys):
    assert main(["sim", "--headless", "--record", "me/demo"]) == 2
    assert "run `ulc-teleop record` on the bus beside it" in capsys.readouterr().err
    assert main(["real", "--interface", "lo", "--headless", "--dataset-root", "/tmp/nowhere"]) == 1
    assert "--record and --dataset-root record through the console" in capsys.readouterr().err


def test_a_stand_up_faster_than_a_second_is_refused_before_connecting(capsys):
    for seconds in ("0", "0.5", "nan", "inf"):
        with pytest.raises(SystemExit) as exit_:
            main(["real", "--interface", "lo", "--headless", "--stand-seconds", seconds])
        assert exit_.value.code == 2 and "at least 1.0 s" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [
    ["record", "--connect", "notanendpoint"],
    ["episode", "start", "--connect", "notanendpoint", "--settle", "0"],
])
def test_a_malformed_bus_endpoint_is_a_message_not_a_traceback(capsys, tmp_path, argv):
    root = tmp_path / "ds"
    rc = main([*argv, *(["--dataset-root", str(root)] if argv[0] == "record" else [])])
    assert rc == 2
    assert "Endpoints must be of the form <protocol>/<address>" in capsys.readouterr().err
    assert not root.exists()  # nothing created before the bus failed


@pytest.mark.parametrize("argv", [
    ["eval", "--json", "x.json", "--seeds", "0"],
    ["eval", "--json", "x.json", "--envs", "-1"],
    ["episode", "start", "--settle", "-1"],
])
def test_counts_and_durations_that_mean_nothing_are_refused_by_the_parser(argv):
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2


def test_eval_checks_where_it_will_write_before_it_runs(capsys, tmp_path):
    rc = main(["eval", "--controller", "baseline", "--json", str(tmp_path), "--seeds", "1"])
    assert rc == 2 and "is a directory" in capsys.readouterr().err
    rc = main(["eval", "--controller", "baseline", "--json", str(tmp_path / "no" / "r.json")])
    assert rc == 2 and "does not exist" in capsys.readouterr().err
