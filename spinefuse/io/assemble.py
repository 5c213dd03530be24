"""From the topics a container reader collected to a `Session`: role choice, decoding, time base, stats.

Shared by the MCAP and rosbags readers. Role choice (documented in data_schema/README.md): an explicit
override wins; otherwise the candidates of a role are ranked by (position in the role's default topic
names, type priority, most messages, topic name), and the choice is reported with the other candidates.
One topic can fill several roles (a custom message carrying both a pose and a wrench); inside a message the
field is found by structure (see `structure.py`), and the chosen field and those passed over are reported.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DecodeError, RoleError
from ..schema import topic_roles
from .options import OpenOptions
from .ros import (
    MessageDecoder,
    PoseSamples,
    RawTopic,
    decode_scalar,
    decode_vectors,
    tf_child_frames,
)
from .session import (
    ROLES,
    FrameSource,
    FrameStream,
    PoseTrack,
    Role,
    RoleChoice,
    ScalarTrack,
    Session,
    StreamInfo,
    TimeBase,
    WrenchTrack,
)
from .structure import TARGETS
from .timing import find_gaps, order_samples, rate_hz

FrameSourceFactory = Callable[[RawTopic, "np.ndarray[Any, Any]", "np.ndarray[Any, Any]"], FrameSource]
"""Builds the lazy frame source of a topic from the indices of the messages kept (in time order) and
their times."""


def rank_candidates(role: Role, topics: list[RawTopic]) -> list[RawTopic]:
    """Candidates of `role`, best first (see the module docstring)."""
    defaults = topic_roles()["roles"][role]["default_topics"]
    found = [t for t in topics if role in t.specs and t.error is None and role not in t.role_errors]

    def rank(t: RawTopic) -> tuple[int, int, int, str]:
        named = defaults.index(t.topic) if t.topic in defaults else len(defaults)
        return named, t.specs[role].priority, -len(t.log_t_ns), t.topic

    return sorted(found, key=rank)


def choose_tf_child(raw: RawTopic, decoder: MessageDecoder, wanted: str | None) -> tuple[str | None, str]:
    """The child frame to follow in a TFMessage topic, and why."""
    counts = tf_child_frames(raw.payloads or [], decoder, raw.msgtype)
    if wanted is not None:
        if wanted not in counts:
            return (
                None,
                f"child frame {wanted!r} not in {raw.topic} (found: {', '.join(sorted(counts)) or 'none'})",
            )
        return wanted, f"child frame {wanted!r} as requested"
    for name in topic_roles()["roles"]["pose"]["tf_child_frames"]:
        if name in counts:
            return name, f"child frame {name!r}: a known probe/flange frame name"
    if not counts:
        return None, "no transforms in the topic"
    best = sorted(counts, key=lambda c: (-counts[c], c))[0]
    return best, (
        f"child frame {best!r}: the most frequent of {', '.join(sorted(counts))}; "
        "name the probe frame with --tf-child-frame"
    )


def assemble_session(
    path: Path,
    fmt: str,
    topics: list[RawTopic],
    decoders: dict[str, MessageDecoder],
    options: OpenOptions,
    frame_source: FrameSourceFactory,
    warnings: list[str],
) -> Session:
    """Choose a topic per role, decode it on the chosen time base and describe every topic."""
    roles: dict[str, RoleChoice] = {}
    used: dict[str, list[Role]] = {}
    session = Session(source=path, format=fmt, time_base=options.time_base, warnings=warnings)
    tracks: dict[str, Any] = {}
    stream_extra: dict[str, dict[str, Any]] = {}
    by_name = {t.topic: t for t in topics}
    for role in ROLES:
        explicit = options.topic_for(role)
        if explicit is not None:
            raw = by_name.get(explicit)
            if raw is None or raw.spec(role) is None:
                what = (
                    "not in the recording"
                    if raw is None
                    else f"of type {raw.msgtype}, which cannot be {role}"
                )
                raise RoleError(
                    path,
                    f"{role} topic {explicit!r} is {what}; topics found: "
                    + ", ".join(f"{t.topic} ({t.msgtype})" for t in topics),
                )
            if raw.error:
                raise RoleError(path, raw.error, topic=raw.topic)
            candidates = [raw]
        else:
            candidates = rank_candidates(role, topics)
        wanted = options.field_for(role)
        if wanted is not None:
            candidates = _with_field(path, role, wanted, candidates)
        choice: RoleChoice | None = None
        for raw in candidates:
            decoder = decoders[raw.encoding]
            try:
                track, extra, reason = _decode_role(role, raw, decoder, options, frame_source, session)
            except (DecodeError, ValueError, KeyError, AttributeError, TypeError, IndexError) as exc:
                detail = exc.detail if isinstance(exc, DecodeError) else str(exc)
                raw.role_errors[role] = f"cannot decode {raw.msgtype}: {detail}"
                warnings.append(f"{raw.topic}: {raw.role_errors[role]}")
                continue
            if track is None:
                warnings.append(f"{raw.topic}: {reason}")
                continue
            tracks[role] = track
            stream_extra.setdefault(raw.topic, {}).update(extra)
            used.setdefault(raw.topic, []).append(role)
            others = tuple(t.topic for t in candidates if t is not raw)
            why = ("requested" if explicit else reason) + (
                f", field {wanted!r} as requested" if wanted else ""
            )
            spec = raw.specs[role]
            choice = RoleChoice(
                role, raw.topic, others, why, spec.describe(), spec.passed_over, spec.decided_by
            )
            break
        if choice is None:
            roles[role] = RoleChoice(
                role, None, tuple(t.topic for t in candidates), _nothing_found(role, topics)
            )
        else:
            roles[role] = choice
    session.pose = tracks.get("pose")
    session.wrench = tracks.get("wrench")
    session.frames = tracks.get("frames")
    session.probability = tracks.get("probability")
    session.roles = tuple(roles[r] for r in ROLES)
    session.streams = tuple(
        _stream_info(t, used.get(t.topic, []), stream_extra.get(t.topic, {})) for t in topics
    )
    return session


def _with_field(path: Path, role: Role, wanted: str, candidates: list[RawTopic]) -> list[RawTopic]:
    """The candidates whose type has the requested field, each set to read it; none is an error."""
    kept = []
    for raw in candidates:
        spec = raw.specs[role].with_field(wanted)
        if spec is not None:
            raw.specs[role] = spec
            kept.append(raw)
    if candidates and not kept:
        found = "; ".join(
            f"{t.topic}: {', '.join(t.specs[role].fields()) or '(the message)'}" for t in candidates
        )
        raise RoleError(path, f"no {role} candidate has a field {wanted!r}; fields found: {found}")
    return kept


def _nothing_found(role: Role, topics: list[RawTopic]) -> str:
    accepted = ", ".join(e["msgtype"] for e in topic_roles()["roles"][role]["types"])
    carried = [t.rsplit("/", 1)[-1] for t, target in TARGETS.items() if target.role == role]
    if carried:
        accepted += f", or a message carrying one of {', '.join(carried)}"
    found = ", ".join(sorted({t.msgtype for t in topics})) or "no topics"
    failed = [
        f"{t.topic}: {t.error or t.role_errors.get(role)}"
        for t in topics
        if role in t.specs and (t.error or role in t.role_errors)
    ]
    tail = f"; unusable candidates: {'; '.join(failed)}" if failed else ""
    return f"looked for {accepted}; found {found}{tail}"


def _times(
    raw: RawTopic, stamps: np.ndarray[Any, Any] | None, base: TimeBase, session: Session
) -> np.ndarray[Any, Any]:
    log = np.asarray(raw.log_t_ns, dtype=np.int64)
    if base == "log":
        return log
    if stamps is None or len(stamps) != len(log) or np.any(stamps <= 0):
        session.warnings.append(f"{raw.topic}: header stamps missing or zero; using log time for this topic")
        return log
    return np.asarray(stamps, dtype=np.int64)


def _decode_role(
    role: Role,
    raw: RawTopic,
    decoder: MessageDecoder,
    options: OpenOptions,
    frame_source: FrameSourceFactory,
    session: Session,
) -> tuple[Any, dict[str, Any], str]:
    reason = f"type {raw.msgtype}" + (
        ", a default topic name" if raw.topic in topic_roles()["roles"][role]["default_topics"] else ""
    )
    spec = raw.specs[role]
    if role == "frames":
        stamps = _head_stamps(raw) if spec.header_at_front else None
        t = _times(raw, stamps, options.time_base, session)
        order = order_samples(t)
        source = frame_source(raw, order.keep, t[order.keep])
        first = source.read(0) if len(order.keep) else None
        extra = {
            "duplicates": order.duplicates,
            "conflicts": order.conflicts,
            "out_of_order": order.out_of_order,
            "t": t[order.keep],
            "frame_shape": None if first is None else tuple(first.shape),
        }
        stream = FrameStream(
            source,
            topic=raw.topic,
            encoding=pixel_encoding(first),
            shape=None if first is None else tuple(first.shape),
        )
        return stream, extra, reason
    if role == "probability":
        values = decode_scalar(raw, decoder, spec)
        t = _times(raw, None, options.time_base, session)
        order = order_samples(t)
        extra = {
            "duplicates": order.duplicates,
            "conflicts": order.conflicts,
            "out_of_order": order.out_of_order,
            "t": t[order.keep],
            "nonfinite": int(np.count_nonzero(~np.isfinite(values))),
        }
        return ScalarTrack(t[order.keep], values[order.keep], "probability", raw.topic), extra, reason
    child = None
    if spec.kind == "tf":
        child, why = choose_tf_child(raw, decoder, options.tf_child_frame)
        if child is None:
            return None, {}, why
        reason = f"{reason}, {why}"
    samples: PoseSamples = decode_vectors(raw, decoder, spec, child)
    log = np.asarray(raw.log_t_ns, dtype=np.int64)[samples.index]
    t = (
        log
        if options.time_base == "log"
        else _times(
            RawTopic(raw.topic, raw.msgtype, raw.encoding, list(log)), samples.stamp_ns, "header", session
        )
    )
    key = samples.values.view(np.int64).sum(axis=1)  # a cheap fingerprint of the sample for dedupe
    order = order_samples(t, key)
    v = samples.values[order.keep]
    extra = {
        "duplicates": order.duplicates,
        "conflicts": order.conflicts,
        "out_of_order": order.out_of_order,
        "t": t[order.keep],
        "nonfinite": int(np.count_nonzero(~np.all(np.isfinite(v), axis=1))),
    }
    if role == "pose":
        v[:, 3:] = _unit_quaternions(v[:, 3:], raw.topic, session)
        return (
            PoseTrack(t[order.keep], v[:, :3], v[:, 3:], raw.topic, samples.frame_id, samples.child_frame_id),
            extra,
            reason,
        )
    return WrenchTrack(t[order.keep], v[:, :3], v[:, 3:], raw.topic, samples.frame_id), extra, reason


def pixel_encoding(image: np.ndarray[Any, Any] | None) -> str:
    """The ROS name of what a frame stream delivers after decoding ('mono8', 'mono16', 'rgb8', …)."""
    if image is None:
        return ""
    bits = 8 * image.dtype.itemsize
    return (
        f"mono{bits}"
        if image.ndim == 2
        else f"rgb{bits}"
        if image.shape[2] == 3
        else f"{image.shape[2]}ch{bits}"
    )


def _unit_quaternions(q: np.ndarray[Any, Any], topic: str, session: Session) -> np.ndarray[Any, Any]:
    """Normalise orientations; say so when they were not unit length (zero ones become NaN)."""
    norm = np.linalg.norm(q, axis=1, keepdims=True)
    off = np.abs(norm[:, 0] - 1.0) > 1e-3
    if np.any(off & np.isfinite(norm[:, 0])):
        session.warnings.append(
            f"{topic}: {int(off.sum())} orientations were not unit quaternions (norm up to "
            f"{float(np.nanmax(norm)):.3g}); normalised"
        )
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(norm > 0, q / norm, np.nan)


def _head_stamps(raw: RawTopic) -> np.ndarray[Any, Any] | None:
    """Header stamps from the first bytes of each frame payload (CDR and ROS 1 put them at bytes 4–12)."""
    heads = getattr(raw, "heads", None)
    if not heads or raw.encoding == "json" or any(len(h) < 12 for h in heads):
        return None
    block = np.frombuffer(b"".join(h[:12] for h in heads), dtype=np.uint8).reshape(-1, 12)
    sec = block[:, 4:8].copy().view("<i4" if raw.encoding == "cdr" else "<u4")[:, 0].astype(np.int64)
    nsec = block[:, 8:12].copy().view("<u4")[:, 0].astype(np.int64)
    return sec * 1_000_000_000 + nsec


def _stream_info(raw: RawTopic, roles: list[Role], extra: dict[str, Any]) -> StreamInfo:
    t = extra.get("t", np.asarray(raw.log_t_ns, dtype=np.int64))
    role = roles[0] if roles else None
    errors = [raw.error] if raw.error else []
    errors += [e for r, e in raw.role_errors.items() if r not in roles]
    return StreamInfo(
        topic=raw.topic,
        msgtype=raw.msgtype,
        count=len(raw.log_t_ns),
        role=role,
        roles=tuple(r for r in ROLES if r in roles),
        fields={r: spec.describe() for r, spec in raw.specs.items() if spec.kind != "scalar"},
        declared_count=raw.declared_count,
        encoding=raw.encoding,
        rate_hz=rate_hz(t),
        start_ns=int(t.min()) if len(t) else None,
        end_ns=int(t.max()) if len(t) else None,
        gaps=find_gaps(t) if role is not None else (),
        duplicates=extra.get("duplicates", 0),
        conflicts=extra.get("conflicts", 0),
        out_of_order=extra.get("out_of_order", 0),
        nonfinite=extra.get("nonfinite", 0),
        frame_shape=extra.get("frame_shape"),
        error="; ".join(errors) or None,
    )
