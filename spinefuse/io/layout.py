"""Batch offsets of a field in CDR or ROS 1 payloads of any layout, computed for all messages at once.

A message type is compiled into the sequence of what it serialises to (fixed-size primitives, strings,
sequences of primitives) with marks where the wanted fields start; the program then runs over every payload
of a topic together, one `numpy` step per field rather than one Python call per message. CDR (XCDR1, as
ROS 2 writes it) aligns each primitive to its size counted from the end of the 4-byte encapsulation header,
and the elements of a sequence only when there are any; ROS 1 packs everything. Layouts with a sequence of
messages or of strings, or wide strings, are not compiled (their readers deserialise message by message).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray, Int64Array
from .structure import MAX_DEPTH, PRIMITIVE_BYTES

MAX_UNROLL = 64
"""Fixed-size arrays of messages or strings longer than this are not compiled."""


@dataclass(frozen=True)
class Op:
    """One step: `fixed` primitives (`size` bytes aligned to `align`), a `string`, a `sequence` of
    `size`-byte primitives, or a `mark` recording where the field `name` starts (aligned to `align`)."""

    kind: Literal["fixed", "string", "sequence", "mark"]
    size: int = 0
    align: int = 1
    name: str = ""


def compile_layout(msgtype: str, fielddefs: dict[str, Any], marks: dict[str, int]) -> tuple[Op, ...] | None:
    """The program of a message type, with a mark before each field path in `marks` (path -> alignment of
    its first primitive); None when the layout cannot be compiled."""
    ops: list[Op] = []

    def emit(path: str, nodetype: int, detail: Any, depth: int) -> bool:
        if path in marks:
            ops.append(Op("mark", align=marks[path], name=path))
        if depth > MAX_DEPTH:
            return False
        if nodetype == 1:
            if detail[0] == "string":
                ops.append(Op("string"))
                return True
            size = PRIMITIVE_BYTES.get(detail[0])
            if size is None:
                return False
            ops.append(Op("fixed", size, size))
            return True
        if nodetype == 2:
            if detail not in fielddefs:
                return False
            for name, node in fielddefs[detail][1]:
                if not emit(f"{path}.{name}" if path else name, int(node[0]), node[1], depth + 1):
                    return False
            return True
        (inner_type, inner), count = detail
        inner_type = int(inner_type)
        if inner_type == 1 and inner[0] in PRIMITIVE_BYTES:
            size = PRIMITIVE_BYTES[inner[0]]
            ops.append(Op("fixed", size * int(count), size) if nodetype == 3 else Op("sequence", size, size))
            return True
        if nodetype != 3 or int(count) > MAX_UNROLL:
            return False
        return all(emit(f"{path}[{i}]", inner_type, inner, depth + 1) for i in range(int(count)))

    if not emit("", 2, msgtype, 0) or any(name not in {op.name for op in ops} for name in marks):
        return None
    return tuple(ops)


class _Payloads:
    """All payloads of a topic in one buffer, with each one's data start and length."""

    def __init__(self, payloads: Sequence[bytes], encoding: str) -> None:
        lengths = np.fromiter((len(p) for p in payloads), dtype=np.int64, count=len(payloads))
        self.buf = np.frombuffer(b"".join(payloads), dtype=np.uint8)
        skip = 4 if encoding == "cdr" else 0  # CDR: the encapsulation header
        self.start = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64) + skip
        self.size = lengths - skip

    def u32(self, pos: Int64Array) -> Int64Array | None:
        if np.any(pos + 4 > self.size):
            return None
        i = self.start + pos
        b = self.buf
        out: Int64Array = (
            b[i].astype(np.int64) | b[i + 1].astype(np.int64) << 8 | b[i + 2].astype(np.int64) << 16
        ) | b[i + 3].astype(np.int64) << 24
        return out

    def take(self, at: Int64Array, nbytes: int) -> npt.NDArray[np.uint8] | None:
        """`nbytes` from each payload's data at `at`, one row per payload."""
        if np.any(at + nbytes > self.size):
            return None
        rows: npt.NDArray[np.uint8] = self.buf[(self.start + at)[:, None] + np.arange(nbytes)]
        return rows


def run_layout(
    ops: tuple[Op, ...], payloads: Sequence[bytes], encoding: str
) -> tuple[_Payloads, dict[str, Int64Array]] | None:
    """Where each mark falls in every payload (offsets from the data start); None when a payload does not
    fit the layout (too short, too long, big-endian CDR)."""
    data = _Payloads(payloads, encoding)
    cdr = encoding == "cdr"
    if cdr and len(payloads) and np.any(data.buf[data.start - 3] != 1):
        return None  # big-endian or XCDR2 encapsulation
    pos = np.zeros(len(payloads), dtype=np.int64)
    marks: dict[str, Int64Array] = {}

    def aligned(p: Int64Array, a: int) -> Int64Array:
        return (p + a - 1) // a * a if cdr and a > 1 else p

    for op in ops:
        if op.kind == "fixed":
            pos = aligned(pos, op.align) + op.size
        elif op.kind == "mark":
            marks[op.name] = aligned(pos, op.align)
        else:
            pos = aligned(pos, 4)
            count = data.u32(pos)
            if count is None:
                return None
            pos = pos + 4
            if op.kind == "string":
                pos = pos + count  # CDR counts the terminating NUL, ROS 1 has none
            else:
                pos = np.where(count > 0, aligned(pos, op.align), pos) + count * op.size
    slack = data.size - pos
    if np.any(slack < 0) or np.any(slack > (3 if cdr else 0)):
        return None  # the layout does not account for every byte: not this type
    return data, marks


def batch_values(
    ops: tuple[Op, ...],
    payloads: Sequence[bytes],
    encoding: str,
    value: str,
    n: int,
    stamp: str | None,
) -> tuple[Int64Array, FloatArray] | None:
    """Header stamps [ns] (-1 without `stamp`) and the `n` float64 starting at the field `value` of every
    payload; None when the payloads do not fit the layout."""
    ran = run_layout(ops, payloads, encoding)
    if ran is None:
        return None
    data, marks = ran
    raw = data.take(marks[value], 8 * n)
    if raw is None:
        return None
    values = np.ascontiguousarray(raw).view("<f8").reshape(len(payloads), n)
    stamps = np.full(len(payloads), -1, dtype=np.int64)
    if stamp is not None:
        head = data.take(marks[stamp], 8)
        if head is None:
            return None
        head = np.ascontiguousarray(head)
        sec = head[:, :4].copy().view("<i4" if encoding == "cdr" else "<u4")[:, 0].astype(np.int64)
        nsec = head[:, 4:].copy().view("<u4")[:, 0].astype(np.int64)
        stamps = sec * 1_000_000_000 + nsec
    return stamps, values.astype(np.float64, copy=False)
