"""The labelling server over HTTP, and the page in a real headless Chromium (skipped without one)."""

from __future__ import annotations

import json
import os
import shutil
import socket
import threading
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from spinefuse.errors import ConfigError, SchemaError
from spinefuse.io.fingerprint import input_sha256
from spinefuse.label import LabelServer, open_workspace
from spinefuse.label.document import labels_path
from spinefuse_cli.main import app


@pytest.fixture
def served(recording: Path) -> Iterator[LabelServer]:
    server = LabelServer(open_workspace(recording), port=0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield server
    server.shutdown()
    thread.join(5)


def _get(url: str) -> tuple[int, bytes, str]:
    with urllib.request.urlopen(url, timeout=10) as r:
        return r.status, r.read(), r.headers["Content-Type"]


def _post(url: str, doc: Any) -> tuple[int, dict[str, Any]]:
    request = urllib.request.Request(
        url, data=json.dumps(doc).encode(), headers={"Content-Type": "application/json"}, method="POST"
    )
    try:
        with urllib.request.urlopen(request, timeout=10) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read())


def test_session_frames_save_and_export(served: LabelServer, recording: Path) -> None:
    status, body, kind = _get(served.url + "api/session")
    data = json.loads(body)
    ws = served.workspace
    assert status == 200 and kind == "application/json"
    assert data["frames"]["count"] == len(ws.session.frames) > 0
    assert data["sha256"] == input_sha256(recording)
    labels = ws.session.labels.levels
    carried = [{"level": s.level, "start_mm": s.start_mm, "end_mm": s.end_mm} for s in labels]
    assert data["initial_source"] == "recording" and data["levels"] == carried and carried
    assert len(data["force"]) == len(data["grid_mm"])
    status, png, kind = _get(served.url + "api/frame/3")
    assert kind == "image/png" and png.startswith(b"\x89PNG")
    levels = [
        {"level": "L5", "start_mm": 20.0, "end_mm": 45.0},
        {"level": "L4", "start_mm": 60.0, "end_mm": 80.0},
    ]
    assert _post(served.url + "api/draft", {"levels": levels})[0] == 200
    assert ws.draft_file.is_file()
    status, reply = _post(served.url + "api/save", {"levels": levels})
    assert status == 200 and reply["backup"] is None
    saved = json.loads(labels_path(recording).read_text())
    assert saved["levels"] == levels and saved["recording_sha256"] == input_sha256(recording)
    assert not ws.draft_file.exists()
    overlapping = [{"level": "L5", "start_mm": 20.0, "end_mm": 65.0}, levels[1]]
    status, reply = _post(served.url + "api/save", {"levels": overlapping})
    assert status == 400 and "overlaps" in reply["error"]
    assert json.loads(labels_path(recording).read_text())["levels"] == levels
    _, csv_text, _ = _get(served.url + "api/export.csv")
    rows = csv_text.decode().splitlines()
    assert rows[0] == "frame,t_ns,class" and len(rows) == len(ws.session.frames) + 1
    inside = [i for i, p in enumerate(ws.frame_positions_mm) if 60.0 <= p <= 80.0]
    assert inside and all(rows[i + 1].endswith(",L4") for i in inside)


def test_draft_restores_unsaved_edits_and_foreign_labels_are_refused(recording: Path) -> None:
    ws = open_workspace(recording)
    ws.draft_file.write_text(
        json.dumps(
            {"recording_sha256": ws.sha256, "levels": [{"level": "L5", "start_mm": 5.0, "end_mm": 25.0}]}
        )
    )
    again = open_workspace(recording)
    assert again.initial_source == "draft" and again.initial[0].start_mm == 5.0
    assert "restored" in again.notes[0]
    labels_path(recording).write_text(
        json.dumps(
            {
                "schema_version": 1,
                "recording_sha256": "0" * 64,
                "levels": [{"level": "L5", "start_mm": 1.0, "end_mm": 2.0}],
            }
        )
    )
    ws.draft_file.unlink()
    with pytest.raises(SchemaError, match="another recording"):
        open_workspace(recording)


def test_port_in_use_is_a_clear_error(recording: Path) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        with pytest.raises(ConfigError, match=f"port {port} on 127.0.0.1 is in use"):
            LabelServer(open_workspace(recording), port=port)
        result = CliRunner().invoke(app, ["label", str(recording), "--port", str(port), "--no-browser"])
    assert result.exit_code == 1 and result.output.count("Error:") == 1 and "--port" in result.output


def test_cli_import_and_export_csv(recording: Path, tmp_path: Path) -> None:
    ws = open_workspace(recording)
    pos = ws.frame_positions_mm
    classes = np.where((pos > 30) & (pos < 50), "L5", np.where((pos > 70) & (pos < 90), "L4", "gap"))
    source = tmp_path / "frames.csv"
    source.write_text("frame,class\n" + "".join(f"{i},{c}\n" for i, c in enumerate(classes)))
    runner = CliRunner()
    result = runner.invoke(app, ["label", str(recording), "--import-csv", str(source)])
    assert result.exit_code == 0, result.output
    doc = json.loads(labels_path(recording).read_text())
    assert [lv["level"] for lv in doc["levels"]] == ["L5", "L4"]
    l5 = doc["levels"][0]
    assert l5["start_mm"] == pytest.approx(pos[classes == "L5"].min(), abs=1e-3)
    assert l5["end_mm"] == pytest.approx(pos[classes == "L5"].max(), abs=1e-3)
    out = tmp_path / "out.csv"
    result = runner.invoke(app, ["label", str(recording), "--export-csv", str(out)])
    assert result.exit_code == 0, result.output
    exported = [line.rsplit(",", 1)[1] for line in out.read_text().splitlines()[1:]]
    assert len(exported) == len(classes)
    for level in ("L5", "L4"):
        assert [i for i, c in enumerate(exported) if c == level] == list(np.flatnonzero(classes == level))
    copy = tmp_path / "labelled.mcap"
    result = runner.invoke(app, ["label", str(recording), "--into-mcap", str(copy)])
    assert result.exit_code == 0, result.output
    from spinefuse.io import open_session

    relabelled, original = open_session(copy), open_session(recording)
    assert [(s.level, s.start_mm, s.end_mm) for s in relabelled.labels.levels] == [
        (lv["level"], lv["start_mm"], lv["end_mm"]) for lv in doc["levels"]
    ]
    assert [(s.level, s.start_mm) for s in original.labels.levels] != [
        (s.level, s.start_mm) for s in relabelled.labels.levels
    ]
    assert np.array_equal(relabelled.pose.position_m, original.pose.position_m)
    assert len(relabelled.frames) == len(original.frames)
    into_itself = runner.invoke(app, ["label", str(recording), "--into-mcap", str(recording)])
    assert into_itself.exit_code == 1 and "must not overwrite" in into_itself.output


def _chromium() -> tuple[str, str] | None:
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    return (browser, driver) if browser and driver else None


def test_page_in_headless_chromium(served: LabelServer, recording: Path) -> None:
    """Open the page, drag a level's edge on the plot, save, reload, and read the file. Skipped without
    Debian's chromium and chromium-driver, except under CI=true (.ci/run installs them): there it fails."""
    found = _chromium()
    if found is None:
        missing = "Debian's chromium and chromium-driver are not installed"
        if os.environ.get("CI") == "true":
            pytest.fail(f"{missing}; CI must run the real-browser test (.ci/run installs them)")
        pytest.skip(missing)
    webdriver = pytest.importorskip("selenium.webdriver")
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    browser, driver_path = found
    options = webdriver.ChromeOptions()
    options.binary_location = browser
    for flag in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--window-size=1500,900",
    ):
        options.add_argument(flag)
    service = webdriver.ChromeService(executable_path=driver_path)
    labels_path(recording).write_text(
        json.dumps(
            {
                "schema_version": 1,
                "recording_sha256": served.workspace.sha256,
                "levels": [{"level": "L5", "start_mm": 20.0, "end_mm": 45.0}],
            }
        )
    )
    page = webdriver.Chrome(options=options, service=service)
    try:
        page.get(served.url)
        WebDriverWait(page, 20).until(
            lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-ready")
        )
        canvas = page.find_element(By.ID, "plot")
        # canvas pixels → CSS pixels from the element's centre, as ActionChains offsets are
        x_end, x_target, scale, width = page.execute_script(
            "const c = document.getElementById('plot'); const r = c.getBoundingClientRect();"
            "return [spinefuse.xOf(45.0), spinefuse.xOf(55.0), r.width / c.width, r.width];"
        )
        height = canvas.size["height"]
        start_x = x_end * scale - width / 2
        (
            ActionChains(page)
            .move_to_element_with_offset(canvas, round(start_x), 0)
            .click_and_hold()
            .move_by_offset(round((x_target - x_end) * scale), 0)
            .release()
            .perform()
        )
        moved = page.execute_script("return spinefuse.state.levels[0].end_mm")
        assert moved == pytest.approx(55.0, abs=1.5)
        page.find_element(By.TAG_NAME, "body").send_keys("s")
        WebDriverWait(page, 20).until(lambda d: d.find_element(By.ID, "status").text.startswith("saved "))
        doc = json.loads(labels_path(recording).read_text())
        assert doc["levels"][0]["end_mm"] == pytest.approx(moved, abs=1e-3)
        assert labels_path(recording).with_name("scan.labels.json.bak").is_file()
        page.refresh()
        WebDriverWait(page, 20).until(
            lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-ready")
        )
        reloaded = page.execute_script("return spinefuse.state.levels[0].end_mm")
        assert reloaded == pytest.approx(moved, abs=1e-3)
        assert height > 0
    finally:
        page.quit()


def test_shutdown_after_a_ctrl_c_that_beat_the_serve_loop_does_not_wait_forever(recording: Path) -> None:
    server = LabelServer(open_workspace(recording), port=0)

    def interrupted(poll_interval: float = 0.5) -> None:
        raise KeyboardInterrupt  # as a Ctrl-C landing before `http.server`'s loop has begun

    server.httpd.serve_forever = interrupted  # type: ignore[method-assign]
    with pytest.raises(KeyboardInterrupt):
        server.serve_forever()
    closing = threading.Thread(target=server.shutdown, daemon=True)
    closing.start()
    closing.join(5)
    assert not closing.is_alive()  # `http.server`'s own shutdown would wait here for good
    assert server.httpd.socket.fileno() == -1  # the socket is closed
    # never served at all: closing is as prompt
    unused = LabelServer(open_workspace(recording), port=0)
    unused.shutdown()
    assert unused.httpd.socket.fileno() == -1
