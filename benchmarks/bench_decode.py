"""Decode benchmark: pose/wrench payloads of standard and custom layouts, against bare deserialisation.

For each layout, `N` payloads are serialised in memory (CDR) and decoded three ways, alternating, best of
`--repeat` rounds:

* `decode_vectors` (what the readers use: a batch numpy view when the layout allows it, found from the type,
  else one deserialise per message and the values read along the paths found by structure);
* bare `rosbags` `deserialize_cdr` of every payload, nothing else (the baseline: one deserialise per message);
* a hand-written loop that deserialises and copies the values by their known field names (what a decoder
  written for that one type would do).

Targets (ratios against the baseline in the same run): the message-by-message path is at most 1.25× one bare
deserialise per message; the batch paths are at least 5× faster than it.

Usage: python benchmarks/bench_decode.py [--messages 20000] [--repeat 5] [--out results.json]
It is a measurement, not a test: it exits 0 whether or not the targets are met.
"""

from __future__ import annotations

import argparse
import gc
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

LAYOUTS: dict[str, tuple[str, str, str]] = {
    # name: (msgtype, definition, role)
    "WrenchStamped": ("geometry_msgs/msg/WrenchStamped", "", "wrench"),
    "iiwa CartesianWrench 2015": (
        "iiwa_msgs/msg/CartesianWrench",
        "geometry_msgs/WrenchStamped wrench\n",
        "wrench",
    ),
    "iiwa CartesianWrench 2019": (
        "iiwa_msgs/msg/CartesianWrench",
        "std_msgs/Header header\ngeometry_msgs/Wrench wrench\ngeometry_msgs/Wrench inaccuracy\n",
        "wrench",
    ),
    "iiwa CartesianPose 2019": (
        "iiwa_msgs/msg/CartesianPose",
        "geometry_msgs/PoseStamped poseStamped\nRedundancyInformation redundancy\n"
        "================================================================================\n"
        "MSG: iiwa_msgs/RedundancyInformation\nfloat64 e1\nint32 status\nint32 turn\n",
        "pose",
    ),
    "lab ProbeState (nested)": (
        "lab_msgs/msg/ProbeState",
        "std_msgs/Header header\nfloat64 force_x\nfloat64[6] wrench_raw\nProbeReading reading\nstring mode\n"
        "================================================================================\n"
        "MSG: lab_msgs/ProbeReading\ngeometry_msgs/PoseStamped commanded_pose\n"
        "geometry_msgs/PoseStamped pose\ngeometry_msgs/WrenchStamped contact\n",
        "wrench",
    ),
    "lab WithPath (Point[] after)": (
        "lab_msgs/msg/WithPath",
        "std_msgs/Header header\ngeometry_msgs/Wrench wrench\ngeometry_msgs/Point[] path\n",
        "wrench",
    ),
}
STRUCTURAL_TARGET = 1.25
BATCH_TARGET = 5.0


def _default(store: Any, msgtype: str, i: int) -> Any:
    """A message of any registered type with every field filled (numbers from `i`)."""
    from rosbags.typesys.store import Nodetype

    consts, fields = store.fielddefs[msgtype]
    del consts
    values: dict[str, Any] = {}
    for name, (nodetype, detail) in fields:
        if nodetype == Nodetype.NAME:
            values[name] = _default(store, detail, i)
        elif nodetype == Nodetype.BASE:
            kind = detail[0]
            values[name] = (
                "frame" if kind == "string" else float(i % 97) / 7.0 if kind.startswith("float") else i % 100
            )
        else:
            (inner_type, inner), count = detail
            if inner_type == Nodetype.NAME:
                values[name] = [_default(store, inner, i) for _ in range(count or 2)]
            else:
                values[name] = np.full(count or 3, float(i % 5))
    if msgtype == "builtin_interfaces/msg/Time":
        values = {"sec": 1_700_000_000 + i // 100, "nanosec": (i % 100) * 10_000_000}
    return store.types[msgtype](**values)


def _hand_written(role: str, path: str) -> Callable[[Any], list[float]]:
    from operator import attrgetter

    get = attrgetter(path) if path else (lambda m: m)
    if role == "wrench":

        def wrench(msg: Any) -> list[float]:
            w = get(msg)
            return [w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z]

        return wrench

    def pose(msg: Any) -> list[float]:
        p = get(msg)
        o = p.orientation
        return [p.position.x, p.position.y, p.position.z, o.x, o.y, o.z, o.w]

    return pose


def _best_interleaved(cases: dict[str, Callable[[], Any]], repeat: int) -> dict[str, float]:
    """Best time of each case over `repeat` rounds, the cases alternating within each round (so that load
    from other processes falls on all of them alike)."""
    times: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(repeat):
        for name, fn in cases.items():
            gc.collect()
            started = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - started)
    return {name: min(t) for name, t in times.items()}


def bench_layout(name: str, n: int, repeat: int) -> dict[str, Any]:
    from rosbags.typesys import get_types_from_msg

    from spinefuse.io.ros import MessageDecoder, RawTopic, decode_vectors, new_typestore, role_specs

    class _Counting(MessageDecoder):
        """Counts deserialisations: the batch paths make four, the other one per message."""

        calls = 0

        def decode(self, payload: bytes | memoryview, msgtype: str) -> Any:
            self.calls += 1
            return super().decode(payload, msgtype)

    msgtype, text, role = LAYOUTS[name]
    store = new_typestore("cdr")
    if text:
        store.register(get_types_from_msg(text, msgtype))
    payloads = [bytes(store.serialize_cdr(_default(store, msgtype, i), msgtype)) for i in range(n)]
    spec = role_specs(msgtype, store)[role]  # type: ignore[index]
    decoder = MessageDecoder(store, "cdr")
    raw = RawTopic("/t", msgtype, "cdr", list(range(n)), payloads=payloads, specs={spec.role: spec})
    values = _hand_written(role, spec.path)
    width = 6 if role == "wrench" else 7

    def structural() -> Any:
        return decode_vectors(raw, decoder, spec).values

    def bare() -> None:
        for p in payloads:
            store.deserialize_cdr(p, msgtype)

    def by_name() -> Any:
        out = np.empty((n, width))
        for i, p in enumerate(payloads):
            out[i] = values(store.deserialize_cdr(p, msgtype))
        return out

    counting = _Counting(store, "cdr")
    agree = bool(np.array_equal(decode_vectors(raw, counting, spec).values, by_name()))
    batch = counting.calls < n  # the batch paths deserialise four messages, the other one each
    t = _best_interleaved({"decode_vectors": structural, "bare": bare, "by_name": by_name}, repeat)
    ratio = t["decode_vectors"] / t["bare"]
    return {
        "layout": name,
        "msgtype": msgtype,
        "field": spec.describe(),
        "path": "batch" if batch else "per message",
        "messages": n,
        "values_agree": agree,
        "decode_vectors_us_per_msg": t["decode_vectors"] / n * 1e6,
        "bare_deserialize_us_per_msg": t["bare"] / n * 1e6,
        "by_name_us_per_msg": t["by_name"] / n * 1e6,
        "ratio_to_bare": ratio,
        "target": f"<= {1 / BATCH_TARGET:.2f}" if batch else f"<= {STRUCTURAL_TARGET}",
        "met": ratio <= (1 / BATCH_TARGET if batch else STRUCTURAL_TARGET),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=20_000)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    rows = [bench_layout(name, args.messages, args.repeat) for name in LAYOUTS]
    print(f"{args.messages} messages per layout, best of {args.repeat}; µs per message")
    print(f"  {'layout':<29} {'path':<11} {'decode':>7} {'bare':>7} {'by name':>8} {'ratio':>6}  target")
    for r in rows:
        print(
            f"  {r['layout']:<29} {r['path']:<11} {r['decode_vectors_us_per_msg']:7.2f} "
            f"{r['bare_deserialize_us_per_msg']:7.2f} {r['by_name_us_per_msg']:8.2f} "
            f"{r['ratio_to_bare']:6.2f}  "
            f"{r['target']} {'ok' if r['met'] else 'MISSED'}"
            + ("" if r["values_agree"] else "  (VALUES DIFFER)")
        )
        if not r["met"]:
            print(f"TARGET MISSED: {r['layout']} decode/bare {r['ratio_to_bare']:.2f} (target {r['target']})")
    if args.out:
        args.out.write_text(json.dumps({"layouts": rows}, indent=2))


if __name__ == "__main__":
    main()
