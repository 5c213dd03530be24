"""Where labelling starts: draft, labels file, the recording's labels, the bundle's prediction, nothing; and
the ultrasound trace whenever the bundle has a frame CNN."""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

import spinefuse.fusion.bundle as bundle_module
from spinefuse.errors import ConfigError, SpinefuseError
from spinefuse.io import open_session
from spinefuse.label import Extent, LabelServer, labels_path, open_workspace
from spinefuse.label.workspace import label_bundle
from spinefuse_cli.main import app


@pytest.fixture
def no_user_bundle(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """`find_bundle` finds the shipped bundle: no $SPINEFUSE_MODELS, an empty user cache."""
    monkeypatch.delenv(bundle_module.MODELS_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))


@pytest.fixture
def unlabelled(labelled_session: Path, tmp_path: Path) -> Path:
    """The simulated scan without its labels attachment."""
    from spinefuse.io.copy import copy_records, copy_writer
    from spinefuse.io.mcap import LABELS_ATTACHMENT

    out = tmp_path / "bare.mcap"
    with copy_writer(labelled_session, out) as writer:
        copy_records(labelled_session, writer, skip_attachments={LABELS_ATTACHMENT})
    return out


def _levels(extents: list[Extent]) -> list[tuple[str, float, float]]:
    return [(e.level, e.start_mm, e.end_mm) for e in extents]


def test_levels_start_from_the_recording_then_the_labels_file(recording: Path) -> None:
    carried = [(s.level, s.start_mm, s.end_mm) for s in open_session(recording).labels.levels]
    ws = open_workspace(recording)
    assert ws.initial_source == "recording" and _levels(ws.initial) == carried and len(carried) >= 4
    assert any("labels in the recording" in n for n in ws.notes)
    assert ws.us is None  # no frame CNN and no recorded probability stream
    labels_path(recording).write_text(
        json.dumps(
            {
                "schema_version": 1,
                "recording_sha256": ws.sha256,
                "levels": [{"level": "L4", "start_mm": 10.0, "end_mm": 30.0}],
            }
        )
    )
    again = open_workspace(recording)
    assert again.initial_source == "labels file" and _levels(again.initial) == [("L4", 10.0, 30.0)]
    labels_path(recording).unlink()
    assert again.current() == (again.carried, "recording")  # the page falls back to them too


@pytest.mark.usefixtures("no_user_bundle")
def test_recording_labels_win_over_the_bundle_whose_frame_cnn_still_draws_the_trace(recording: Path) -> None:
    bundle, why = label_bundle()
    assert why is None and bundle is not None and bundle.source == "shipped with spinefuse"
    assert bundle.frame_model is not None
    ws = open_workspace(recording, bundle=bundle)
    assert ws.initial_source == "recording" and ws.prediction is None  # the localisers did not run
    assert ws.us is not None and len(ws.us) == len(ws.grid_mm) and np.isfinite(ws.us).mean() > 0.5


@pytest.mark.usefixtures("no_user_bundle")
def test_without_labels_levels_start_from_the_shipped_bundle(unlabelled: Path) -> None:
    assert open_session(unlabelled).labels is None
    assert open_workspace(unlabelled).initial_source == "none"
    bundle, _ = label_bundle()
    assert bundle is not None
    ws = open_workspace(unlabelled, bundle=bundle)
    assert ws.initial_source == "model prediction" and ws.initial == ws.prediction and ws.initial
    assert {e.level for e in ws.initial} <= {"L5", "L4", "L3", "L2", "L1"}
    assert any("prediction of the model bundle" in n for n in ws.notes)
    assert ws.us is not None and np.isfinite(ws.us).any()


def test_no_bundle_anywhere_is_a_note_and_a_broken_one_an_error(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    with pytest.raises(SpinefuseError):
        label_bundle(tmp_path)  # --models DIR without a bundle: an error, as in `analyze`

    def none_found(models: object = None) -> object:
        raise ConfigError("no model bundle found")

    monkeypatch.setattr(bundle_module, "find_bundle", none_found)
    bundle, why = label_bundle()
    assert bundle is None and why is not None and "no model bundle found" in why


@pytest.mark.usefixtures("no_user_bundle")
def test_cli_on_a_simulated_recording_starts_from_its_labels(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """`spinefuse simulate session` then `spinefuse label`, stopped by Ctrl-C once serving."""
    scan = tmp_path / "sim.mcap"
    made = CliRunner().invoke(
        app, ["simulate", "session", "--out", str(scan), "--frame-size", "48x36", "--seed", "3"]
    )
    assert made.exit_code == 0, made.output
    pages: list[dict[str, Any]] = []

    serve_forever = LabelServer.serve_forever

    def serve(self: LabelServer) -> None:
        pages.append(self.workspace.page_data())
        # Ctrl-C while serving, raised where Ctrl-C raises it. Not by `_thread.interrupt_main`, which does
        # nothing where SIGINT is ignored (a test run as a background job inherits it so): the server then
        # never stops.
        threading.Timer(0.3, self.httpd.shutdown).start()
        serve_forever(self)
        raise KeyboardInterrupt

    monkeypatch.setattr(LabelServer, "serve_forever", serve)
    result = CliRunner().invoke(app, ["label", str(scan), "--port", "0", "--no-browser"])
    assert result.exit_code == 0, result.output
    assert "levels start from the labels in the recording" in result.output
    (page,) = pages
    carried = open_session(scan).labels.levels
    assert page["initial_source"] == "recording"
    assert [lv["level"] for lv in page["levels"]] == [s.level for s in carried]
    assert page["us"] is not None  # the shipped bundle's frame CNN
    result = CliRunner().invoke(app, ["label", str(scan), "--no-models", "--port", "0", "--no-browser"])
    assert result.exit_code == 0, result.output
    assert pages[-1]["us"] is None and pages[-1]["initial_source"] == "recording"
