"""The batch layout walk against rosbags' own (de)serialiser, on layouts with every kind of field."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from spinefuse.io.layout import batch_values, compile_layout, run_layout

MIXED = """bool a
string s
int16[] i16
float32[3] f3
Inner[2] inners
uint64 u
float64[] weights
geometry_msgs/Wrench wrench
string tail
char c
================================================================================
MSG: lab_msgs/Inner
uint8 b
string name
float64 d
"""
N = 60


def _store(ros1: bool) -> Any:
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(MIXED, "lab_msgs/msg/Mixed"))
    store.register(
        get_types_from_msg("geometry_msgs/Wrench w\ngeometry_msgs/Point[] path\n", "lab_msgs/msg/Pts")
    )
    store.register(get_types_from_msg("string[] names\ngeometry_msgs/Wrench w\n", "lab_msgs/msg/Names"))
    return store


def _messages(store: Any) -> list[Any]:
    rng = np.random.default_rng(7)
    t = store.types
    vec = t["geometry_msgs/msg/Vector3"]
    out = []
    for k in range(N):
        f = rng.normal(size=6)
        out.append(
            t["lab_msgs/msg/Mixed"](
                a=bool(k % 2),
                s="x" * int(rng.integers(0, 9)),
                i16=rng.integers(-5, 5, size=int(rng.integers(0, 4))).astype(np.int16),
                f3=rng.normal(size=3).astype(np.float32),
                inners=[
                    t["lab_msgs/msg/Inner"](b=j, name="n" * int(rng.integers(0, 5)), d=float(k * 10 + j))
                    for j in range(2)
                ],
                u=k,
                weights=rng.normal(size=int(rng.integers(0, 3))),
                wrench=t["geometry_msgs/msg/Wrench"](
                    force=vec(x=f[0], y=f[1], z=f[2]), torque=vec(x=f[3], y=f[4], z=f[5])
                ),
                tail="t" * int(rng.integers(0, 6)),
                c=65 + k % 26,
            )
        )
    return out


@pytest.mark.parametrize("ros1", [False, True])
def test_walk_finds_every_field_of_a_mixed_layout(ros1: bool) -> None:
    store = _store(ros1)
    msgs = _messages(store)
    serialize = store.serialize_ros1 if ros1 else store.serialize_cdr
    payloads = [bytes(serialize(m, "lab_msgs/msg/Mixed")) for m in msgs]
    ops = compile_layout("lab_msgs/msg/Mixed", store.fielddefs, {"wrench": 8, "inners[1].d": 8})
    assert ops is not None
    encoding = "ros1" if ros1 else "cdr"
    found = batch_values(ops, payloads, encoding, "wrench", 6, None)
    assert found is not None
    stamps, values = found
    expected = [[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z, *_torque(m)] for m in msgs]
    np.testing.assert_array_equal(values, np.array(expected))
    np.testing.assert_array_equal(stamps, -1)
    inner = batch_values(ops, payloads, encoding, "inners[1].d", 1, None)
    assert inner is not None
    np.testing.assert_array_equal(inner[1][:, 0], [m.inners[1].d for m in msgs])


def _torque(m: Any) -> list[float]:
    return [m.wrench.torque.x, m.wrench.torque.y, m.wrench.torque.z]


def test_sequences_of_messages_or_strings_are_not_compiled() -> None:
    store = _store(False)
    assert compile_layout("lab_msgs/msg/Pts", store.fielddefs, {"w": 8}) is None
    assert compile_layout("lab_msgs/msg/Names", store.fielddefs, {"w": 8}) is None
    assert compile_layout("lab_msgs/msg/Mixed", store.fielddefs, {"no_such_field": 8}) is None


def test_payloads_of_another_layout_or_byte_order_are_refused() -> None:
    store = _store(False)
    msgs = _messages(store)
    ops = compile_layout("lab_msgs/msg/Mixed", store.fielddefs, {"wrench": 8})
    assert ops is not None
    good = [bytes(store.serialize_cdr(m, "lab_msgs/msg/Mixed")) for m in msgs]
    assert run_layout(ops, good, "cdr") is not None
    big = [bytes(store.serialize_cdr(m, "lab_msgs/msg/Mixed", little_endian=False)) for m in msgs]
    assert run_layout(ops, big, "cdr") is None
    wrench = store.types["geometry_msgs/msg/Wrench"]
    vec = store.types["geometry_msgs/msg/Vector3"]
    other = [
        bytes(
            store.serialize_cdr(
                wrench(force=vec(x=1.0, y=2.0, z=3.0), torque=vec(x=0.0, y=0.0, z=0.0)),
                "geometry_msgs/msg/Wrench",
            )
        )
    ] * 3
    assert run_layout(ops, other, "cdr") is None  # runs past the end
    assert run_layout(ops, [p + b"\0" * 8 for p in good], "cdr") is None  # bytes left over
