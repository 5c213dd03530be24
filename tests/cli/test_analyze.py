"""`spinefuse analyze` and `spinefuse train default` on the command line: files, table, exit codes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from spinefuse_cli.main import app

runner = CliRunner()


def test_analyze_writes_every_report_file(labelled_session: Path, tiny_bundle: Path, tmp_path: Path) -> None:
    out = tmp_path / "report"
    result = runner.invoke(
        app, ["analyze", str(labelled_session), "--models", str(tiny_bundle), "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["report.json", "levels.csv", "levels.png", "report.md", "report.html"]
    )
    assert "SIMULATED" in result.output and "Levels of scan.mcap" in result.output
    doc = json.loads((out / "report.json").read_text())
    hashes = json.loads((tiny_bundle / "bundle.json").read_text())
    assert set(doc["methods"]) == set(hashes["localisers"])
    assert doc["options"]["signal_check"]["enabled"] is True
    assert set(doc["signal_check"]["signals"]) == {"force", "us"}


def test_analyze_json_and_default_out(
    labelled_session: Path, tiny_bundle: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    copy = tmp_path / "s.mcap"
    copy.write_bytes(labelled_session.read_bytes())
    monkeypatch.setenv("SPINEFUSE_MODELS", str(tiny_bundle))
    result = runner.invoke(
        app,
        [
            "analyze",
            str(copy),
            "--json",
            "--stride",
            "5",
            "--no-reliance",
            "--abstain-below",
            "0.25",
            "--no-signal-check",
        ],
    )
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert doc["options"]["scoring"]["stride"] == 5 and doc["options"]["reliance"] is False
    assert doc["options"]["levels"]["abstain_below"] == 0.25
    for method in doc["methods"].values():
        assert all(lv["abstained"] == (lv["confidence"] < 0.25) for lv in method["levels"])
    assert doc["options"]["signal_check"]["enabled"] is False
    assert not any(m["abstained"] for m in doc["methods"].values())
    assert (tmp_path / "s-report" / "report.html").is_file()


def test_analyze_errors_are_one_line(
    tmp_path: Path, tiny_bundle: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("SPINEFUSE_MODELS", str(tmp_path / "no-models"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.setattr("spinefuse.fusion.bundle.SHIPPED_BUNDLE", tmp_path / "not-shipped")
    missing_models = runner.invoke(app, ["analyze", str(tmp_path / "x.mcap")])
    assert missing_models.exit_code == 1
    assert missing_models.output.count("Error:") == 1 and "spinefuse train default" in missing_models.output
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(b"not a recording at all")
    result = runner.invoke(app, ["analyze", str(broken), "--models", str(tiny_bundle)])
    assert result.exit_code == 1 and result.output.count("Error:") == 1 and "broken.mcap" in result.output
    assert not (tmp_path / "broken-report").exists()
    bad_stride = runner.invoke(app, ["analyze", str(broken), "--models", str(tiny_bundle), "--stride", "0"])
    assert bad_stride.exit_code == 1 and "--stride" in bad_stride.output
    assert (
        runner.invoke(app, ["train", "default", "--subjects", "2", "--out", str(tmp_path / "m")]).exit_code
        == 1
    )


def test_analyze_runs_with_the_shipped_bundle_and_says_so(
    labelled_session: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from spinefuse.fusion.bundle import SHIPPED_BUNDLE

    if not (SHIPPED_BUNDLE / "bundle.json").is_file():
        pytest.fail(f"the shipped bundle {SHIPPED_BUNDLE} is missing")
    monkeypatch.delenv("SPINEFUSE_MODELS", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "empty-cache"))
    out = tmp_path / "report"
    result = runner.invoke(app, ["analyze", str(labelled_session), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "(shipped with spinefuse)" in result.output
    doc = json.loads((out / "report.json").read_text())
    assert doc["models"]["source"] == "shipped with spinefuse"
    assert doc["models"]["trained_on"]["simulated"] is True
    shipped = {
        v for v, rel in json.loads((SHIPPED_BUNDLE / "bundle.json").read_text())["localisers"].items() if rel
    }
    assert shipped == {"fusion", "force", "us"}
    # every shipped method ran, or abstained because its signal failed the check (these frames are tiny)
    for v in shipped:
        m = doc["methods"][v]
        assert m["ran"] or (m["abstained"] and "vertebral pattern" in m["reason"]), (v, m["reason"])
    assert doc["methods"]["force"]["ran"]


def test_train_default_refuses_a_folder_that_is_not_a_bundle(tmp_path: Path) -> None:
    target = tmp_path / "data"
    target.mkdir()
    (target / "scan.mcap").write_bytes(b"precious")
    result = runner.invoke(app, ["train", "default", "--out", str(target)])
    assert result.exit_code == 1 and result.output.count("Error:") == 1
    assert "not a spinefuse model bundle" in result.output
    assert (target / "scan.mcap").read_bytes() == b"precious" and len(list(tmp_path.iterdir())) == 1


@pytest.mark.external
def test_a_saturated_probability_column_abstains(external: Path, tiny_bundle: Path, tmp_path: Path) -> None:
    """The real scan, its CNN column replaced by 0.98 on every frame: US-only abstains, naming the figure."""
    import csv

    rows = list(csv.DictReader((external / "spine-us" / "Move_thread_output0.csv").open()))
    path = tmp_path / "saturated.csv"
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows([r | {"Frame_Probability": "0.98"} for r in rows])
    result = runner.invoke(
        app, ["analyze", str(path), "--models", str(tiny_bundle), "--out", str(tmp_path / "r")]
    )
    assert result.exit_code == 0, result.output
    assert "US: abstained (the ultrasound signal shows no vertebral pattern" in result.output
    doc = json.loads((tmp_path / "r" / "report.json").read_text())
    assert (
        doc["methods"]["us"]["abstained"] is True
        and "contrast 0.000 < 0.05" in doc["methods"]["us"]["reason"]
    )
    assert doc["signal_check"]["signals"]["us"]["contrast"] == 0.0


def test_analyze_takes_every_recording_option(
    labelled_session: Path, tiny_bundle: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import spinefuse.analyze as analyze_module
    from spinefuse.errors import ConfigError

    seen = {}

    def analyse(recording: Path, bundle: object, options: object, **kwargs: object) -> None:
        seen.update(kwargs)
        raise ConfigError("stopped before the analysis")

    monkeypatch.setattr(analyze_module, "analyze_session", analyse)
    args = ["--tf-child-frame", "probe_tip", "--time-base", "header", "--pose-topic", "/p"]
    result = runner.invoke(app, ["analyze", str(labelled_session), "--models", str(tiny_bundle), *args])
    assert result.exit_code == 1 and "stopped before the analysis" in result.output
    options = seen["open_options"]
    assert (options.tf_child_frame, options.time_base, options.pose_topic) == ("probe_tip", "header", "/p")
