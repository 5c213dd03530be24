"""Find what a ROS message carries by the types along its structure, whatever its fields are named.

A message type is walked field by field through its definition (the recording's own, or the standard ROS 2
types); every nested message of one of these types is a *candidate*, and the walk does not descend into it:

| type found | role | values read | header |
|---|---|---|---|
| `geometry_msgs/PoseStamped` | pose | its `pose` | its own |
| `geometry_msgs/Pose` | pose | itself | nearest enclosing |
| `geometry_msgs/TransformStamped` | pose | its `transform` | its own |
| `geometry_msgs/Transform` | pose | itself | nearest enclosing |
| `geometry_msgs/WrenchStamped` | wrench | its `wrench` | its own |
| `geometry_msgs/Wrench` | wrench | itself | nearest enclosing |
| `sensor_msgs/Image`, `sensor_msgs/CompressedImage` | frames | itself | its own |

The walk skips arrays and sequences (which element would be meant is not knowable; `tf2_msgs/TFMessage` is
handled by its type) and stops eight levels deep. The *nearest enclosing* header is the first
`std_msgs/Header` field (by type, any name) of the closest message on the path from the candidate up to
the top that has one; without any, samples carry no header stamp and the `header` time base falls back to
log time.

**When several candidates fill one role in one message** the first rule that separates them decides:

1. the name hint of the fields on the path: a path with a word such as *measured*, *actual*, *current*,
   *state*, *feedback* or *estimated* before a neutral one, and a neutral one before a path with a word
   such as *command*, *cmd*, *target*, *desired*, *goal*, *setpoint*, *reference*, *inaccuracy*, *error*,
   *offset* or *limit* (the full lists: `MEASURED_WORDS`, `NOT_MEASURED_WORDS`; words are the parts of a
   field name split at `_` and at lower-to-upper case changes);
2. the shallowest path (fewest fields from the top);
3. the first in definition order.

The chosen path, and each candidate passed over with the rule that passed it over, are reported by
`spinefuse inspect`; a mapping file's `fields` names another (`RoleSpec.with_field`). A message that
carries an image is read as a frames stream only. The rule is also in data_schema/README.md.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace
from typing import Any, Literal

from .session import Role

HEADER = "std_msgs/msg/Header"
MAX_DEPTH = 8


@dataclass(frozen=True)
class _Target:
    role: Role
    kind: str
    value: str  # field inside the found type that holds the values ("" = the found type itself)
    header: str | None  # field inside the found type holding its own header


TARGETS: dict[str, _Target] = {
    "geometry_msgs/msg/PoseStamped": _Target("pose", "pose", "pose", "header"),
    "geometry_msgs/msg/Pose": _Target("pose", "pose", "", None),
    "geometry_msgs/msg/TransformStamped": _Target("pose", "transform", "transform", "header"),
    "geometry_msgs/msg/Transform": _Target("pose", "transform", "", None),
    "geometry_msgs/msg/WrenchStamped": _Target("wrench", "wrench", "wrench", "header"),
    "geometry_msgs/msg/Wrench": _Target("wrench", "wrench", "", None),
    "sensor_msgs/msg/Image": _Target("frames", "image", "", "header"),
    "sensor_msgs/msg/CompressedImage": _Target("frames", "compressed_image", "", "header"),
}

MEASURED_WORDS = frozenset(
    {
        "measured",
        "measurement",
        "meas",
        "msr",
        "actual",
        "current",
        "state",
        "feedback",
        "sensed",
        "estimated",
    }
)
NOT_MEASURED_WORDS = frozenset(
    {
        "command", "commanded", "cmd", "target", "desired", "goal", "setpoint", "reference", "ref",
        "planned", "requested", "demand", "inaccuracy", "error", "uncertainty", "tolerance", "offset",
        "bias", "limit", "limits", "stiffness", "damping",
    }
)  # fmt: skip


@dataclass(frozen=True)
class Candidate:
    """One place in a message type that can fill a role.

    `node` is the path to the found message (`""` = the message itself), `path` the path to the values
    (Pose, Transform, Wrench or the image), `header_path` the path to the header whose stamp times the
    values (None without one). `header_at_front`: the header is reached through first fields only, so its
    stamp sits at bytes 4–12 of every payload (CDR and ROS 1). `value_doubles`: how many float64 the values
    are when they are nothing else (Pose 7, Wrench 6). `trailing`: (size, alignment) in bytes of every
    primitive serialised after the values, when all of them have a fixed size (None when a string or
    sequence follows): the values then end at a fixed distance from the end of every payload, which the
    batch decoder uses.
    """

    role: Role
    kind: str
    found_type: str
    node: str
    path: str
    header_path: str | None
    header_at_front: bool
    value_doubles: int | None
    trailing: tuple[tuple[int, int], ...] | None
    hint: int
    depth: int
    order: int

    @property
    def rank(self) -> tuple[int, int, int]:
        return self.hint, self.depth, self.order

    def describe(self) -> str:
        return f"{self.node or '(the message)'} ({self.found_type.replace('/msg/', '/')})"


_WORD = re.compile(r"[A-Z]?[a-z0-9]+|[A-Z]+(?![a-z])")


def words(path: str) -> list[str]:
    """Lower-case words of a field path: 'cmd_pose.targetWrench' -> ['cmd', 'pose', 'target', 'wrench']."""
    return [w.lower() for part in re.split(r"[._]", path) for w in _WORD.findall(part)]


def name_hint(path: str) -> int:
    """0 for a path named like a measurement, 2 like a command, target or error, 1 otherwise."""
    found = set(words(path))
    if found & NOT_MEASURED_WORDS:
        return 2
    if found & MEASURED_WORDS:
        return 0
    return 1


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix and name else prefix or name


def _fields(fielddefs: dict[str, Any], msgtype: str) -> list[tuple[str, int, Any]]:
    """(name, nodetype, detail) of the fields of a message type; rosbags' Nodetype 2 is a nested message."""
    return [(name, int(node[0]), node[1]) for name, node in fielddefs[msgtype][1]]


def _double_count(fielddefs: dict[str, Any], msgtype: str, depth: int = 0) -> int | None:
    """How many float64 a message type holds when it holds nothing else (Pose: 7), else None."""
    if msgtype not in fielddefs or depth > MAX_DEPTH:
        return None
    total = 0
    for _name, nodetype, detail in _fields(fielddefs, msgtype):
        if nodetype == 1 and detail[0] == "float64":
            total += 1
        elif nodetype == 2:
            inner = _double_count(fielddefs, detail, depth + 1)
            if inner is None:
                return None
            total += inner
        else:
            return None
    return total or None


PRIMITIVE_BYTES = {
    "bool": 1, "byte": 1, "char": 1, "int8": 1, "uint8": 1, "int16": 2, "uint16": 2,
    "int32": 4, "uint32": 4, "float32": 4, "int64": 8, "uint64": 8, "float64": 8,
}  # fmt: skip


def _fixed(
    fielddefs: dict[str, Any], nodetype: int, detail: Any, depth: int = 0
) -> list[tuple[int, int]] | None:
    """(size, alignment) of each primitive a field serialises to, when its size is fixed; else None."""
    if nodetype == 1:  # base type: ('float64', 0); strings have no fixed size
        size = PRIMITIVE_BYTES.get(detail[0])
        return None if size is None else [(size, size)]
    if nodetype == 2:
        if detail not in fielddefs or depth > MAX_DEPTH:
            return None
        out: list[tuple[int, int]] = []
        for _name, inner_type, inner in _fields(fielddefs, detail):
            part = _fixed(fielddefs, inner_type, inner, depth + 1)
            if part is None:
                return None
            out += part
        return out
    if nodetype == 3:  # fixed-size array: ((nodetype, detail), count), no length prefix
        (inner_type, inner), count = detail
        part = _fixed(fielddefs, int(inner_type), inner, depth + 1)
        return None if part is None else part * int(count)
    return None  # sequences


def trailing_bytes(trailing: tuple[tuple[int, int], ...], encoding: str) -> int | None:
    """Bytes after the values in a payload: ROS 1 packs; CDR aligns each primitive to its size counted from
    the values' end (8-aligned, as they are float64). None when a CDR payload could end in padding."""
    if encoding == "ros1":
        return sum(size for size, _ in trailing)
    pos = 0
    for size, align in trailing:
        pos = -(-pos // align) * align + size
    return pos if pos % 4 == 0 else None


@dataclass(frozen=True)
class _Level:
    """A message on the path from the top to a candidate: its path, type, whether it is reached through
    first fields only (`front`), and the index of the field the path follows into (`child`)."""

    path: str
    msgtype: str
    front: bool
    child: int = -1


def _header_field(fielddefs: dict[str, Any], msgtype: str) -> tuple[str, bool] | None:
    """The first std_msgs/Header field of a type (by type, any name) and whether it is the first field."""
    for i, (name, nodetype, detail) in enumerate(_fields(fielddefs, msgtype)):
        if nodetype == 2 and detail == HEADER:
            return name, i == 0
    return None


def find_candidates(msgtype: str, fielddefs: dict[str, Any]) -> list[Candidate]:
    """Every candidate in a message type, in definition order (see the module docstring)."""
    out: list[Candidate] = []

    def visit(level: _Level, stack: list[_Level]) -> None:
        name = level.msgtype
        target = TARGETS.get(name)
        if target is not None:
            out.append(_candidate(fielddefs, target, level, stack, len(out)))
            return
        if name not in fielddefs or len(stack) >= MAX_DEPTH or name == HEADER:
            return
        for i, (fname, nodetype, detail) in enumerate(_fields(fielddefs, name)):
            if nodetype != 2:
                continue
            child = _Level(_join(level.path, fname), detail, level.front and i == 0)
            visit(child, [*stack, replace(level, child=i)])

    visit(_Level("", msgtype, True), [])
    return out


def _after(fielddefs: dict[str, Any], msgtype: str, index: int) -> list[tuple[int, int]] | None:
    """The fixed-size primitives of the fields of `msgtype` after field `index`; None if one is not."""
    out: list[tuple[int, int]] = []
    for _name, nodetype, detail in _fields(fielddefs, msgtype)[index + 1 :]:
        part = _fixed(fielddefs, nodetype, detail)
        if part is None:
            return None
        out += part
    return out


def _candidate(
    fielddefs: dict[str, Any], target: _Target, level: _Level, stack: list[_Level], order: int
) -> Candidate:
    header_path: str | None = None
    at_front = False
    if target.header is not None:
        header_path, at_front = _join(level.path, target.header), level.front
    else:
        for ancestor in reversed(stack):
            found = _header_field(fielddefs, ancestor.msgtype) if ancestor.msgtype in fielddefs else None
            if found is not None:
                header_path = _join(ancestor.path, found[0])
                at_front = ancestor.front and found[1]
                break
    doubles: int | None = None
    trailing: list[tuple[int, int]] | None = None
    if target.role != "frames" and level.msgtype in fielddefs:
        value_type, trailing = level.msgtype, []
        if target.value:
            names = [f[0] for f in _fields(fielddefs, level.msgtype)]
            index = names.index(target.value)
            value_type = _fields(fielddefs, level.msgtype)[index][2]
            trailing = _after(fielddefs, level.msgtype, index)
        for ancestor in reversed(stack):
            after = _after(fielddefs, ancestor.msgtype, ancestor.child) if trailing is not None else None
            trailing = None if after is None or trailing is None else trailing + after
        doubles = _double_count(fielddefs, value_type)
    return Candidate(
        role=target.role,
        kind=target.kind,
        found_type=level.msgtype,
        node=level.path,
        path=_join(level.path, target.value),
        header_path=header_path,
        header_at_front=at_front,
        value_doubles=doubles,
        trailing=None if trailing is None else tuple(trailing),
        hint=name_hint(level.path),
        depth=len([p for p in level.path.split(".") if p]),
        order=order,
    )


HINT_LABELS = {0: "named like a measurement", 1: "neutral name", 2: "named like a command, target or error"}


Rule = Literal["name hint", "depth", "definition order"]


def deciding_rule(chosen: Candidate, other: Candidate) -> Rule:
    """The first rule that separates two candidates of one role."""
    if other.hint != chosen.hint:
        return "name hint"
    return "depth" if other.depth != chosen.depth else "definition order"


def passed_over_because(chosen: Candidate, other: Candidate) -> str:
    """Which rule put `other` behind `chosen`."""
    if other.hint != chosen.hint:
        return f"{HINT_LABELS[other.hint]} (the chosen one: {HINT_LABELS[chosen.hint]})"
    if other.depth != chosen.depth:
        return f"deeper ({other.depth} fields against {chosen.depth})"
    return "later in the definition"


def choose(candidates: list[Candidate]) -> dict[Role, tuple[Candidate, list[tuple[Candidate, str]]]]:
    """The best candidate of each role, with the others and why each was passed over."""
    by_role: dict[Role, list[Candidate]] = {}
    for c in candidates:
        by_role.setdefault(c.role, []).append(c)
    out: dict[Role, tuple[Candidate, list[tuple[Candidate, str]]]] = {}
    for role, found in by_role.items():
        ranked = sorted(found, key=lambda c: c.rank)
        best = ranked[0]
        out[role] = (best, [(c, passed_over_because(best, c)) for c in ranked[1:]])
    return out
