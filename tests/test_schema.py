"""The recording contract: every example validates, broken documents are rejected naming the field."""

from __future__ import annotations

import copy
import json
from importlib import resources
from typing import Any

import jsonschema
import pytest

from spinefuse.schema import DocumentKind, load_schema, topic_roles, validate_document

EXAMPLES: dict[DocumentKind, str] = {
    "metadata": "session.metadata.json",
    "labels": "session.labels.json",
    "manifest": "cohort.manifest.json",
    "mapping": "mapping.json",
}
KINDS: tuple[DocumentKind, ...] = ("metadata", "labels", "manifest", "mapping")


def example(kind: DocumentKind) -> dict[str, Any]:
    path = resources.files("spinefuse.data_schema").joinpath("examples", EXAMPLES[kind])
    doc: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    return doc


def problems_of(kind: DocumentKind, edit: Any) -> list[str]:
    doc = copy.deepcopy(example(kind))
    edit(doc)
    return validate_document(doc, kind)


def assert_rejected(problems: list[str], *words: str) -> None:
    assert problems, "document should have been rejected"
    text = "\n".join(problems)
    for word in words:
        assert word in text, f"no problem mentions {word!r}: {problems}"


@pytest.mark.parametrize("kind", KINDS)
def test_schema_is_valid_draft_2020_12(kind: DocumentKind) -> None:
    schema = load_schema(kind)
    jsonschema.Draft202012Validator.check_schema(schema)
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert schema["$id"] and schema["title"]


@pytest.mark.parametrize("kind", KINDS)
def test_every_field_has_a_description(kind: DocumentKind) -> None:
    schema = load_schema(kind)
    defs = schema.get("$defs", {})

    def walk(node: dict[str, Any], where: str) -> None:
        for name, sub in node.get("properties", {}).items():
            ref = sub.get("$ref", "")
            target = defs.get(ref.rsplit("/", 1)[-1], {}) if ref.startswith("#/$defs/") else {}
            assert sub.get("description") or target.get("description"), f"{where}{name} has no description"
            walk(sub, f"{where}{name}.")
            if isinstance(sub.get("items"), dict):
                walk(sub["items"], f"{where}{name}[].")

    walk(schema, "")


@pytest.mark.parametrize("kind", KINDS)
def test_example_validates(kind: DocumentKind) -> None:
    assert validate_document(example(kind), kind) == []


def test_examples_are_two_space_indented() -> None:
    for name in EXAMPLES.values():
        text = resources.files("spinefuse.data_schema").joinpath("examples", name).read_text(encoding="utf-8")
        assert text == json.dumps(json.loads(text), indent=2, ensure_ascii=False) + "\n", name


def test_example_labels_are_ordered_and_about_35_mm_apart() -> None:
    levels = example("labels")["levels"]
    assert [lv["level"] for lv in levels] == ["L5", "L4", "L3", "L2", "L1"]
    for lv in levels:
        assert lv["end_mm"] > lv["start_mm"] and lv["end_ns"] > lv["start_ns"]
        assert 30 <= lv["end_mm"] - lv["start_mm"] <= 40


def test_example_manifest_splits_are_by_subject() -> None:
    manifest = example("manifest")
    subjects = {s["subject_id"] for s in manifest["subjects"]}
    in_splits = [sid for ids in manifest["splits"].values() for sid in ids]
    assert sorted(in_splits) == sorted(subjects) and len(set(in_splits)) == len(in_splits)
    assert {s["subject_id"] for s in manifest["sessions"]} <= subjects


# --- metadata ---


def test_metadata_minimal_document_is_valid() -> None:
    assert validate_document({"schema_version": 1, "subject_id": "S01"}, "metadata") == []


@pytest.mark.parametrize("bmi", [5, 75, "24"])
def test_metadata_bad_bmi_names_bmi(bmi: Any) -> None:
    assert_rejected(problems_of("metadata", lambda d: d.update(bmi=bmi)), "bmi")


def test_metadata_missing_subject_id() -> None:
    assert_rejected(problems_of("metadata", lambda d: d.pop("subject_id")), "subject_id")


def test_metadata_wrong_schema_version() -> None:
    assert_rejected(problems_of("metadata", lambda d: d.update(schema_version=2)), "schema_version")


def test_metadata_unknown_key_rejected() -> None:
    assert_rejected(problems_of("metadata", lambda d: d.update(bmii=24.1)), "bmii")


def test_metadata_sweep_first_side_is_valid() -> None:
    for side in ("right", "left"):
        assert problems_of("metadata", lambda d, side=side: d.update(sweep_first_side=side)) == []


def test_metadata_extra_object_is_free_form() -> None:
    assert problems_of("metadata", lambda d: d.update(extra={"anything": [1, {"x": None}]})) == []


@pytest.mark.parametrize(
    ("edit", "word"),
    [
        (lambda d: d.update(sex="f"), "sex"),
        (lambda d: d.update(speed_mm_s=0), "speed_mm_s"),
        (lambda d: d.update(force_setpoint_n=-1), "force_setpoint_n"),
        (lambda d: d["probe"].update(type="curved"), "probe/type"),
        (lambda d: d["probe"].update(orientation="axial"), "probe/orientation"),
        (lambda d: d["probe"].update(depth="4 cm"), "depth"),
        (lambda d: d.update(recorded_at="14/05/2024 10:32"), "recorded_at"),
        (lambda d: d.update(simulated="yes"), "simulated"),
        (lambda d: d.update(simulator={"name": "sim", "seed": -3}), "simulator/seed"),
        (lambda d: d.update(dataset=0), "dataset"),
        (lambda d: d.update(sweep_first_side="middle"), "sweep_first_side"),
    ],
)
def test_metadata_bad_field_is_named(edit: Any, word: str) -> None:
    assert_rejected(problems_of("metadata", edit), word)


# --- labels ---


def test_labels_level_with_time_only_is_valid() -> None:
    doc = {"schema_version": 1, "levels": [{"level": "L3", "start_ns": 10, "end_ns": 20}]}
    assert validate_document(doc, "labels") == []


def test_labels_missing_levels() -> None:
    assert_rejected(problems_of("labels", lambda d: d.pop("levels")), "levels")


def test_labels_unknown_level_name() -> None:
    assert_rejected(problems_of("labels", lambda d: d["levels"][0].update(level="L6")), "levels/0/level")


def test_labels_level_without_extent_rejected() -> None:
    doc = {"schema_version": 1, "levels": [{"level": "L5"}]}
    assert_rejected(validate_document(doc, "labels"), "levels/0")


def test_labels_level_with_half_a_pair_rejected() -> None:
    doc = {"schema_version": 1, "levels": [{"level": "L5", "start_ns": 1, "end_ns": 2, "start_mm": 20.0}]}
    assert_rejected(validate_document(doc, "labels"), "end_mm")


def test_labels_seconds_instead_of_ns_rejected() -> None:
    assert_rejected(
        problems_of("labels", lambda d: d["levels"][1].update(start_ns=1715675528.125)), "levels/1/start_ns"
    )


def test_labels_facet_side_middle_rejected() -> None:
    facet = {"level": "L3", "side": "middle", "position_mm": 12.5}
    assert_rejected(problems_of("labels", lambda d: d.update(facets=[facet])), "facets/0/side", "middle")


def test_labels_facet_needs_a_position_or_time() -> None:
    assert (
        problems_of("labels", lambda d: d.update(facets=[{"level": "L3", "side": "left", "t_ns": 5}])) == []
    )
    assert_rejected(
        problems_of("labels", lambda d: d.update(facets=[{"level": "L3", "side": "left"}])), "facets/0"
    )


def test_labels_unknown_key_rejected() -> None:
    assert_rejected(problems_of("labels", lambda d: d.update(frame_labels=[])), "frame_labels")


def test_labels_bad_time_base_rejected() -> None:
    assert_rejected(
        problems_of("labels", lambda d: d["coordinate"].update(time_base="ros")), "coordinate/time_base"
    )


# --- manifest ---


def test_manifest_session_without_path_rejected() -> None:
    assert_rejected(problems_of("manifest", lambda d: d["sessions"][0].pop("path")), "sessions/0", "path")


def test_manifest_subject_bad_bmi_rejected() -> None:
    assert_rejected(problems_of("manifest", lambda d: d["subjects"][2].update(bmi=5)), "subjects/2/bmi")


def test_manifest_split_must_list_subject_ids() -> None:
    assert_rejected(problems_of("manifest", lambda d: d["splits"].update(test="S09")), "splits/test")
    assert_rejected(problems_of("manifest", lambda d: d["splits"].update(test=["S09", "S09"])), "splits/test")


def test_manifest_unknown_session_key_rejected() -> None:
    assert_rejected(problems_of("manifest", lambda d: d["sessions"][1].update(lables="x.json")), "lables")


def test_manifest_missing_sessions() -> None:
    assert_rejected(problems_of("manifest", lambda d: d.pop("sessions")), "sessions")


# --- mapping ---


def test_mapping_empty_is_valid() -> None:
    assert validate_document({}, "mapping") == []


def test_mapping_keys_are_the_open_options_fields() -> None:
    from dataclasses import fields

    from spinefuse.io.options import OpenOptions

    assert set(load_schema("mapping")["properties"]) == {f.name for f in fields(OpenOptions)}


def test_mapping_unknown_key_rejected() -> None:
    assert_rejected(problems_of("mapping", lambda d: d.update(pose_topik="/pose")), "pose_topik")


def test_mapping_position_of_length_2_rejected() -> None:
    assert_rejected(
        problems_of("mapping", lambda d: d["csv_columns"].update(position=["X", "Y"])), "csv_columns/position"
    )


def test_mapping_unknown_csv_role_rejected() -> None:
    assert_rejected(problems_of("mapping", lambda d: d["csv_columns"].update(velocity="v")), "velocity")


def test_mapping_two_orientations_rejected() -> None:
    quat = ["qx", "qy", "qz", "qw"]
    assert_rejected(
        problems_of("mapping", lambda d: d["csv_columns"].update(orientation=quat)), "csv_columns"
    )


@pytest.mark.parametrize(
    ("edit", "word"),
    [
        (lambda d: d.update(time_base="bag"), "time_base"),
        (lambda d: d.update(position_unit="cm"), "position_unit"),
        (lambda d: d.update(time_unit="min"), "time_unit"),
        (lambda d: d.update(wrench_topic=""), "wrench_topic"),
    ],
)
def test_mapping_bad_value_is_named(edit: Any, word: str) -> None:
    assert_rejected(problems_of("mapping", edit), word)


def test_mapping_example_loads_into_open_options(tmp_path: Any) -> None:
    from spinefuse.io.options import load_mapping

    path = tmp_path / "mapping.json"
    path.write_text(json.dumps(example("mapping")))
    options = load_mapping(path)
    assert options.csv_columns["rotvec"] == ["Rx", "Ry", "Rz"]
    assert options.metadata_path == (tmp_path / "session.metadata.json").resolve()


# --- topics.json ---


def test_topics_has_the_four_roles() -> None:
    roles = topic_roles()["roles"]
    assert set(roles) == {"pose", "wrench", "frames", "probability"}
    for name, role in roles.items():
        assert role["types"], name
        assert role["default_topics"], name
        assert all(t["msgtype"] and isinstance(t["priority"], int) for t in role["types"]), name
        assert len(set(role["default_topics"])) == len(role["default_topics"]), name
    assert roles["pose"]["tf_child_frames"]


def test_readme_names_every_default_topic() -> None:
    readme = resources.files("spinefuse.data_schema").joinpath("README.md").read_text(encoding="utf-8")
    for role in topic_roles()["roles"].values():
        for topic in role["default_topics"]:
            assert f"`{topic}`" in readme, topic


def test_a_valid_document_is_remembered_and_an_invalid_one_always_checked(tmp_path, monkeypatch) -> None:
    """The second check of the same valid document needs no jsonschema (a fresh process imports none); a
    changed document is checked again, and its problems are listed every time."""
    import json
    import os
    import subprocess
    import sys

    from spinefuse.fusion.bundle import SHIPPED_BUNDLE

    doc = json.loads((SHIPPED_BUNDLE / "bundle.json").read_text())
    code = (
        "import json, sys\n"
        "from spinefuse.schema import validate_document\n"
        "doc = json.loads(open(sys.argv[1]).read())\n"
        "print(json.dumps([validate_document(doc, 'bundle'), 'jsonschema' in sys.modules]))\n"
    )
    env = os.environ | {"SPINEFUSE_VALIDATED_CACHE": str(tmp_path / "validated")}
    path = tmp_path / "bundle.json"

    def check(d: object) -> list[object]:
        path.write_text(json.dumps(d))
        out = subprocess.run(
            [sys.executable, "-c", code, str(path)], env=env, capture_output=True, text=True, check=True
        )
        return list(json.loads(out.stdout))

    assert check(doc) == [[], True]  # checked, and remembered
    assert check(doc) == [[], False]  # remembered: no jsonschema
    broken = dict(doc, schema_version="one")
    for _ in range(2):
        problems, imported = check(broken)
        assert problems and imported
