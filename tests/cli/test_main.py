"""The command line: exit codes, exact messages, JSON output, help for every command."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from spinefuse_cli.main import app

runner = CliRunner()
META = {"schema_version": 1, "subject_id": "S07", "bmi": 24.0}


def _session(path: Path, *, moving: bool = True, metadata: dict[str, object] | None = META) -> Path:
    from spinefuse.io.writer import SessionWriter

    n = 200
    t = 1_000_000_000 + np.arange(n, dtype=np.int64) * 10_000_000
    y = np.linspace(0.0, 0.15 if moving else 0.0, n)
    with SessionWriter(path, metadata=metadata) as w:
        w.write_pose(t, np.c_[np.zeros(n), y, np.zeros(n)], np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)))
        w.write_wrench(t, np.c_[np.zeros(n), np.sin(y * 100), np.full(n, -10.0)], np.zeros((n, 3)))
        for i in range(0, n, 3):
            w.write_frame(int(t[i]), np.full((8, 10), i % 256, dtype=np.uint8))
    return path


def _commands(group: object, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    """Every leaf command of the Typer app, as argument tuples."""
    import typer.main

    click_group = typer.main.get_command(group) if not hasattr(group, "commands") else group
    found: list[tuple[str, ...]] = []
    for name, command in getattr(click_group, "commands", {}).items():
        if hasattr(command, "commands"):
            found += _commands(command, (*prefix, name))
        else:
            found.append((*prefix, name))
    return found


def test_the_command_tree_is_what_we_document() -> None:
    assert sorted(_commands(app)) == sorted(
        [
            ("inspect",),
            ("validate",),
            ("version",),
            ("analyze",),
            ("capture",),
            ("facet",),
            ("replay",),
            ("figures",),
            ("label",),
            ("reproduce",),
            ("cohort", "run"),
            ("cohort", "report"),
            ("simulate", "session"),
            ("simulate", "cohort"),
            ("train", "cnn"),
            ("train", "fusion"),
            ("train", "default"),
            ("train", "facet"),
            ("train", "bundle"),
            ("train", "quantize"),
            ("train", "adapt"),
        ]
    )


@pytest.mark.parametrize("command", _commands(app))
def test_every_command_has_help(command: tuple[str, ...]) -> None:
    result = runner.invoke(app, [*command, "--help"])
    assert result.exit_code == 0
    assert "Usage" in result.output
    assert len(result.output.strip().splitlines()) > 4


def test_inspect_json_describes_roles_and_counts(tmp_path: Path) -> None:
    path = _session(tmp_path / "s.mcap")
    result = runner.invoke(app, ["inspect", str(path), "--json"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    roles = {r["role"]: r["topic"] for r in doc["roles"]}
    assert roles == {
        "pose": "/spinefuse/pose",
        "wrench": "/spinefuse/wrench",
        "frames": "/spinefuse/frames",
        "probability": None,
    }
    counts = {s["topic"]: s["count"] for s in doc["streams"]}
    assert counts == {"/spinefuse/pose": 200, "/spinefuse/wrench": 200, "/spinefuse/frames": 67}
    assert doc["frames"] == {"count": 67, "shape": [8, 10], "encoding": "mono8"}
    assert doc["time_base"] == "log"
    assert doc["duration_s"] == pytest.approx(1.99)
    assert doc["metadata"]["subject_id"] == "S07"


def test_inspect_tables_name_roles(tmp_path: Path) -> None:
    result = runner.invoke(app, ["inspect", str(_session(tmp_path / "s.mcap"))])
    assert result.exit_code == 0
    assert "/spinefuse/wrench" in result.stdout and "time base log" in result.stdout


def test_validate_valid_session_exits_zero(tmp_path: Path) -> None:
    result = runner.invoke(app, ["validate", str(_session(tmp_path / "s.mcap")), "--json"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert doc["ok"] is True
    assert [p["message"] for p in doc["problems"]] == [
        "no labels: the session can be analysed but not scored"
    ]


def test_validate_lists_every_problem_and_exits_two(tmp_path: Path) -> None:
    path = _session(tmp_path / "still.mcap", moving=False, metadata=None)
    result = runner.invoke(app, ["validate", str(path), "--json"])
    assert result.exit_code == 2
    messages = [p["message"] for p in json.loads(result.stdout)["problems"] if p["severity"] == "error"]
    assert any(m.startswith("no session metadata") for m in messages)
    assert any("the robot never moves (probe travels 0.0 mm)" in m for m in messages)


def test_missing_file_is_one_error_line(tmp_path: Path) -> None:
    missing = tmp_path / "nope.mcap"
    result = runner.invoke(app, ["inspect", str(missing)])
    assert result.exit_code == 1
    assert result.stderr.strip() == f"Error: {missing}: no such file or folder"
    assert "Traceback" not in result.output


def test_bad_time_base_is_a_usage_error(tmp_path: Path) -> None:
    result = runner.invoke(app, ["inspect", str(_session(tmp_path / "s.mcap")), "--time-base", "gps"])
    assert result.exit_code == 2
    assert "time base must be 'log' or 'header'" in result.output


def test_override_naming_a_missing_topic_is_refused(tmp_path: Path) -> None:
    path = _session(tmp_path / "s.mcap")
    result = runner.invoke(app, ["inspect", str(path), "--wrench-topic", "/ft"])
    assert result.exit_code == 1
    assert "wrench topic '/ft' is not in the recording" in result.stderr


def test_mapping_file_sets_options(tmp_path: Path) -> None:
    path = _session(tmp_path / "s.mcap")
    mapping = tmp_path / "map.json"
    mapping.write_text(json.dumps({"time_base": "header"}))
    result = runner.invoke(app, ["inspect", str(path), "--json", "--mapping", str(mapping)])
    assert result.exit_code == 0
    assert json.loads(result.stdout)["time_base"] == "header"
    result = runner.invoke(
        app, ["inspect", str(path), "--json", "--mapping", str(mapping), "--time-base", "log"]
    )
    assert json.loads(result.stdout)["time_base"] == "log"  # the command line wins over the mapping
    mapping.write_text(json.dumps({"pose_topik": "/x"}))
    result = runner.invoke(app, ["inspect", str(path), "--mapping", str(mapping)])
    assert result.exit_code == 1
    assert result.stderr.startswith(f"Error: {mapping}: ")
    assert "pose_topik" in result.stderr


def test_console_script_prints_no_traceback(tmp_path: Path) -> None:
    empty = tmp_path / "empty.bag"
    empty.write_bytes(b"")
    proc = subprocess.run(
        [sys.executable, "-c", "from spinefuse_cli.main import run; run()", "inspect", str(empty)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 1
    assert proc.stderr.strip() == f"Error: {empty}: the file is empty (0 bytes)"


def _iiwa_wrench_mcap(path: Path) -> Path:
    """An MCAP of iiwa_stack's current CartesianWrench (header, wrench, inaccuracy), defined inside it."""
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    msgtype = "iiwa_msgs/msg/CartesianWrench"
    store = get_typestore(Stores.ROS2_HUMBLE)
    text = "std_msgs/Header header\ngeometry_msgs/Wrench wrench\ngeometry_msgs/Wrench inaccuracy\n"
    store.register(get_types_from_msg(text, msgtype))
    t = store.types
    vec = t["geometry_msgs/msg/Vector3"]
    with path.open("wb") as f:
        writer = Writer(f)
        writer.start(profile="ros2")
        schema = writer.register_schema(
            msgtype, "ros2msg", store.generate_msgdef(msgtype, ros_version=2)[0].encode()
        )
        channel = writer.register_channel("/iiwa/state/CartesianWrench", "cdr", schema)
        for i in range(5):
            header = t["std_msgs/msg/Header"](
                stamp=t["builtin_interfaces/msg/Time"](sec=i, nanosec=0), frame_id="ee"
            )
            wrench = t["geometry_msgs/msg/Wrench"](
                force=vec(x=0.0, y=float(i), z=-10.0), torque=vec(x=0, y=0, z=0)
            )
            msg = t[msgtype](header=header, wrench=wrench, inaccuracy=wrench)
            data = bytes(store.serialize_cdr(msg, msgtype))
            writer.add_message(channel, log_time=i * 10**9, data=data, publish_time=i * 10**9)
        writer.finish()
    return path


def test_inspect_says_which_field_was_read_and_which_was_passed_over(tmp_path: Path) -> None:
    path = _iiwa_wrench_mcap(tmp_path / "iiwa.mcap")
    doc = json.loads(runner.invoke(app, ["inspect", str(path), "--json"]).stdout)
    wrench = next(r for r in doc["roles"] if r["role"] == "wrench")
    assert wrench["field"] == "wrench (geometry_msgs/Wrench wrench)"
    assert wrench["passed_over"] == [
        "inaccuracy (geometry_msgs/Wrench): named like a command, target or error "
        "(the chosen one: neutral name)"
    ]
    result = runner.invoke(app, ["inspect", str(path)], terminal_width=200)
    assert result.exit_code == 0, result.output
    assert (
        "wrench: field wrench (geometry_msgs/Wrench wrench) of /iiwa/state/CartesianWrench; passed over "
        "inaccuracy (geometry_msgs/Wrench): named like a command" in " ".join(result.stdout.split())
    )


def test_inspect_reports_the_force_convention(labelled_session: Path) -> None:
    result = runner.invoke(app, ["inspect", str(labelled_session)])
    assert result.exit_code == 0, result.output
    line = next(x for x in result.stdout.splitlines() if x.startswith("Force convention:"))
    assert line.startswith("Force convention: reaction, from the evidence") and "lag -0." in line
    doc = json.loads(runner.invoke(app, ["inspect", str(labelled_session), "--json"]).stdout)
    assert doc["force_convention"]["decision"] == "reaction"
    assert {e["name"] for e in doc["force_convention"]["evidence"]} == {"friction", "lag"}
    declared = runner.invoke(app, ["inspect", str(labelled_session), "--force-convention", "applied"])
    assert declared.exit_code == 0
    assert "Force convention: applied, declared (option)" in declared.stdout
    assert "Warning: force convention: declared 'applied' (option)" in declared.stdout
    bad = runner.invoke(app, ["inspect", str(labelled_session), "--force-convention", "sideways"])
    assert bad.exit_code == 1 and bad.output.count("Error:") == 1 and "--force-convention" in bad.output
