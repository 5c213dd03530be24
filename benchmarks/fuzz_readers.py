"""Fuzzing the four recording readers: mutated MCAP, ROS 1 bag, ROS 2 bag and PLUS files.

The readers' contract (spinefuse/errors.py): a file opens as a `Session` or is refused with a
`SpinefuseError`; no other exception escapes and nothing hangs. Each input here is a small valid recording
(written with `SessionWriter`, the `rosbags` writers, or a PLUS header written by hand) with one to four
mutations applied: bit flips, byte overwrites, truncation, deletion, insertion of random bytes, and splices
(a stretch of the file copied over or into another place of it). The mutated file is opened by the reader
directly (`open_mcap`, `open_rosbag`, `open_plus`), then its pose, wrench, labels and first frames are read.
Anything but a session or a `SpinefuseError` is a crash; a call running past the time limit is a hang.

    .venv/bin/python benchmarks/fuzz_readers.py --n 100000 [--seed 0] [--time-limit 10] [--out fuzz.json]
        [--workdir DIR] [--crashes DIR]

Inputs are shared round-robin between the readers. Each crash or hang is printed with its reader, its
exception and its mutations, and the mutated input is saved under --crashes to reproduce it. The short CI
variant is tests/io/test_fuzz_readers.py (hypothesis, a few hundred inputs).
"""

from __future__ import annotations

import argparse
import json
import random
import shutil
import signal
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

READERS = ("mcap", "rosbag1", "rosbag2", "plus")
KINDS = ("flip", "set", "truncate", "delete", "insert", "splice-over", "splice-in")
T0 = 1_715_675_526_000_000_000

Op = tuple[str, int, int, int]
"""A mutation: (kind, a, b, c); a, b, c are taken modulo the sizes they index."""


class Hang(BaseException):
    """A reader ran past the time limit (BaseException: a reader's `except Exception` cannot swallow it)."""


@dataclass(frozen=True)
class Seed:
    """A valid recording: its files (relative name → bytes) and the one the reader opens."""

    reader: str
    name: str
    files: dict[str, bytes]
    opened: str
    """The path the reader is given, relative to the seed's folder ('.' for a bag folder)."""


# --------------------------------------------------------------------------------------------- seeds


def _image(i: int, h: int = 12, w: int = 16) -> np.ndarray:
    return ((np.arange(h * w).reshape(h, w) * 3 + 11 * i) % 251).astype(np.uint8)


def _mcap_seed(root: Path, compression: str) -> Seed:
    from spinefuse.io.writer import SessionWriter

    path = root / f"scan-{compression}.mcap"
    labels = {"schema_version": 1, "levels": [{"level": "L5", "start_mm": 1.0, "end_mm": 4.0}]}
    with SessionWriter(path, compression=compression, chunk_size=700, labels=labels) as w:
        for i in range(5):
            t = T0 + np.arange(3, dtype=np.int64) * 10_000_000 + i * 30_000_000
            pos = np.c_[np.full(3, 0.4), (3 * i + np.arange(3)) * 1e-3, np.full(3, 0.2)]
            w.write_pose(t, pos, np.tile([0.0, 0.0, 0.0, 1.0], (3, 1)))
            w.write_wrench(t, np.c_[np.zeros(3), np.full(3, 0.1 * i), np.full(3, -10.0)], np.zeros((3, 3)))
            w.write_frame(int(t[-1]) + 1_000_000, _image(i))
    return Seed("mcap", f"mcap-{compression}", {path.name: path.read_bytes()}, path.name)


def _ros_messages(store: Any, ros1: bool) -> list[tuple[str, str, int, Any]]:
    types = store.types
    out = []
    for i in range(12):
        t = T0 + i * 10_000_000
        sec, nsec = divmod(t, 1_000_000_000)
        stamp = types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)
        extra = {"seq": i} if ros1 else {}
        header = types["std_msgs/msg/Header"](stamp=stamp, frame_id="base", **extra)
        vec = types["geometry_msgs/msg/Vector3"]
        pose = types["geometry_msgs/msg/PoseStamped"](
            header=header,
            pose=types["geometry_msgs/msg/Pose"](
                position=types["geometry_msgs/msg/Point"](x=0.4, y=i * 1e-3, z=0.2),
                orientation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            ),
        )
        wrench = types["geometry_msgs/msg/WrenchStamped"](
            header=header,
            wrench=types["geometry_msgs/msg/Wrench"](
                force=vec(x=0.0, y=0.1 * i, z=-10.0), torque=vec(x=0.0, y=0.0, z=0.0)
            ),
        )
        out.append(("/pose", "geometry_msgs/msg/PoseStamped", t, pose))
        out.append(("/wrench", "geometry_msgs/msg/WrenchStamped", t + 1, wrench))
        if i % 3 == 0:
            img = _image(i, 6, 8)
            image = types["sensor_msgs/msg/Image"](
                header=header,
                height=6,
                width=8,
                encoding="mono8",
                is_bigendian=0,
                step=8,
                data=img.reshape(-1),
            )
            out.append(("/image", "sensor_msgs/msg/Image", t + 2, image))
    return out


def _ros1_seed(root: Path) -> Seed:
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    path = root / "scan.bag"
    with Writer(path) as writer:
        conns: dict[str, Any] = {}
        for topic, msgtype, t, msg in _ros_messages(store, ros1=True):
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(conns[topic], t, store.serialize_ros1(msg, msgtype))
    return Seed("rosbag1", "rosbag1", {path.name: path.read_bytes()}, path.name)


def _ros2_seed(root: Path) -> Seed:
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    path = root / "bag"
    with Writer(path, version=9) as writer:
        conns: dict[str, Any] = {}
        for topic, msgtype, t, msg in _ros_messages(store, ros1=False):
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(conns[topic], t, store.serialize_cdr(msg, msgtype))
    files = {p.name: p.read_bytes() for p in sorted(path.iterdir()) if p.is_file()}
    assert "metadata.yaml" in files and any(n.endswith(".db3") for n in files), files
    return Seed("rosbag2", "rosbag2-sqlite", files, ".")


def _plus_seed(root: Path, compress: bool) -> Seed:
    import zlib

    n, h, w = 4, 6, 8
    data = np.stack([_image(k, h, w) for k in range(n)]).tobytes()
    if compress:
        data = zlib.compress(data)
    lines = ["ObjectType = Image", "NDims = 3", "BinaryData = True", "BinaryDataByteOrderMSB = False"]
    lines += [f"CompressedData = {compress}"] + ([f"CompressedDataSize = {len(data)}"] if compress else [])
    lines += [f"DimSize = {w} {h} {n}", "ElementType = MET_UCHAR", "ElementSpacing = 0.2 0.2 1"]
    lines += ["UltrasoundImageOrientation = MF"]
    for k in range(n):
        lines += [
            f"Seq_Frame{k:04d}_ProbeToTrackerTransform = 0 -1 0 {100.0 * k} 1 0 0 -20 0 0 1 5.5 0 0 0 1",
            f"Seq_Frame{k:04d}_ProbeToTrackerTransformStatus = OK",
            f"Seq_Frame{k:04d}_Timestamp = {10.0 + 0.1 * k:.3f}",
            f"Seq_Frame{k:04d}_ImageStatus = OK",
        ]
    lines.append("ElementDataFile = LOCAL")
    name = f"scan-{'zlib' if compress else 'raw'}.mha"
    return Seed(
        "plus",
        f"plus-{'zlib' if compress else 'raw'}",
        {name: ("\n".join(lines) + "\n").encode() + data},
        name,
    )


def build_seeds(root: Path) -> dict[str, list[Seed]]:
    """Every reader's valid seed recordings, written under `root` (each must open as a session)."""
    root.mkdir(parents=True, exist_ok=True)
    seeds = {
        "mcap": [_mcap_seed(root, "none"), _mcap_seed(root, "zstd"), _mcap_seed(root, "lz4")],
        "rosbag1": [_ros1_seed(root)],
        "rosbag2": [_ros2_seed(root)],
        "plus": [_plus_seed(root, False), _plus_seed(root, True)],
    }
    for reader, group in seeds.items():
        for seed in group:
            folder = root / f"check-{seed.name}"
            outcome = run_one(seed, [], folder)
            if outcome != "session":
                raise RuntimeError(f"seed {seed.name} of {reader} does not open: {outcome}")
    return seeds


# ----------------------------------------------------------------------------------------- mutations


def mutate(data: bytes, ops: Sequence[Op]) -> bytes:
    """`data` with each mutation of `ops` applied in turn."""
    buf = bytearray(data)
    for kind, a, b, c in ops:
        n = len(buf)
        if kind == "truncate":
            del buf[a % (n + 1) :]
        elif n == 0:
            continue
        elif kind == "flip":
            buf[a % n] ^= 1 << (b % 8)
        elif kind == "set":
            buf[a % n] = b % 256
        elif kind == "delete":
            del buf[a % n : a % n + 1 + b % 64]
        elif kind == "insert":
            rng = random.Random(c)
            buf[a % n : a % n] = bytes(rng.randrange(256) for _ in range(1 + b % 32))
        elif kind in ("splice-over", "splice-in"):
            start = a % n
            piece = bytes(buf[start : start + 1 + b % 256])
            at = c % n
            if kind == "splice-over":
                buf[at : at + len(piece)] = piece
            else:
                buf[at:at] = piece
        else:
            raise ValueError(f"unknown mutation {kind!r}")
    return bytes(buf)


def random_ops(rng: random.Random) -> list[Op]:
    """One to four mutations (truncation rarer: it hides what follows)."""
    ops: list[Op] = []
    for _ in range(rng.choice((1, 1, 2, 2, 3, 4))):
        kind = rng.choice(KINDS[:2] * 3 + KINDS[2:])
        ops.append((kind, rng.randrange(1 << 30), rng.randrange(1 << 16), rng.randrange(1 << 30)))
    return ops


# ---------------------------------------------------------------------------------------------- run


@contextmanager
def time_limit(seconds: float) -> Iterator[None]:
    """Raise `Hang` in the main thread when the block runs past `seconds` (Unix `setitimer`)."""

    def alarm(signum: int, frame: Any) -> None:
        raise Hang(f"ran past {seconds:g} s")

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def _reader(name: str) -> Callable[..., Any]:
    if name == "mcap":
        from spinefuse.io.mcap import open_mcap

        return open_mcap
    if name == "plus":
        from spinefuse.io.plus import open_plus

        return open_plus
    from spinefuse.io.rosbag import open_rosbag

    return open_rosbag


def exercise(reader: str, path: Path) -> None:
    """Open `path` with the reader and read what a user would: streams, labels, the first frames."""
    from spinefuse.io import OpenOptions

    session = _reader(reader)(path, OpenOptions())
    for stream in (session.pose, session.wrench):
        if stream is not None:
            float(np.nansum(stream.t_ns[:3]))
    if session.frames is not None:
        for i in range(min(len(session.frames), 3)):
            session.frames[i].image.sum()
        if len(session.frames):
            session.frames[len(session.frames) - 1].image.sum()
    if session.labels is not None:
        len(session.labels.levels)


def write_input(seed: Seed, target: str, ops: Sequence[Op], folder: Path) -> Path:
    """The seed's files in `folder` (emptied first) with `target` mutated; returns the path to open."""
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    for name, data in seed.files.items():
        (folder / name).write_bytes(mutate(data, ops) if name == target else data)
    return folder / seed.opened if seed.opened != "." else folder


def run_one(
    seed: Seed, ops: Sequence[Op], folder: Path, target: str | None = None, limit_s: float = 10.0
) -> str:
    """'session' or 'refused'; raises the reader's exception when it is anything else, `Hang` past
    `limit_s`."""
    from spinefuse.errors import SpinefuseError

    path = write_input(seed, target or next(iter(seed.files)), ops, folder)
    try:
        with time_limit(limit_s):
            exercise(seed.reader, path)
    except SpinefuseError:
        return "refused"
    return "session"


def fuzz(n: int, seed: int, workdir: Path, crashes: Path, limit_s: float) -> dict[str, Any]:
    seeds = build_seeds(workdir / "seeds")
    rng = random.Random(seed)
    stats = {
        r: {"inputs": 0, "session": 0, "refused": 0, "crash": 0, "hang": 0, "seconds": 0.0} for r in READERS
    }
    found: list[dict[str, Any]] = []
    start = time.perf_counter()
    done = 0
    try:
        done = _loop(n, rng, seeds, stats, found, workdir, crashes, limit_s, start)
    except KeyboardInterrupt:  # Ctrl-C (SIGINT): stop and report what ran
        done = sum(st["inputs"] for st in stats.values())
        print(f"interrupted after {done} inputs", flush=True)
    wall = time.perf_counter() - start
    return {
        "inputs": done,
        "asked": n,
        "seed": seed,
        "time_limit_s": limit_s,
        "wall_s": round(wall, 1),
        "readers": stats,
        "found": found,
    }


def _loop(
    n: int,
    rng: random.Random,
    seeds: dict[str, list[Seed]],
    stats: dict[str, dict[str, Any]],
    found: list[dict[str, Any]],
    workdir: Path,
    crashes: Path,
    limit_s: float,
    start: float,
) -> int:
    for i in range(n):
        reader = READERS[i % len(READERS)]
        s = rng.choice(seeds[reader])
        target = rng.choice(sorted(s.files))
        ops = random_ops(rng)
        t0 = time.perf_counter()
        folder = workdir / "inputs" / reader
        try:
            outcome = run_one(s, ops, folder, target, limit_s)
        except Hang as exc:
            outcome, error = "hang", str(exc)
        except Exception as exc:  # a crash: what the fuzzing is for
            outcome, error = "crash", f"{type(exc).__name__}: {exc}"
            tb = traceback.extract_tb(exc.__traceback__)[-1]
            error += f" at {Path(tb.filename).name}:{tb.lineno}"
        st = stats[reader]
        st["inputs"] += 1
        st[outcome] += 1
        st["seconds"] += time.perf_counter() - t0
        if outcome in ("crash", "hang"):
            keep = crashes / f"{len(found):04d}-{reader}"
            shutil.copytree(folder, keep, dirs_exist_ok=True)
            found.append(
                {
                    "reader": reader,
                    "seed": s.name,
                    "target": target,
                    "ops": ops,
                    "error": error,
                    "saved": str(keep),
                }
            )
            print(
                f"{outcome.upper()} {reader} ({s.name}, {target}): {error}; ops {ops}; saved {keep}",
                flush=True,
            )
        if (i + 1) % 1000 == 0:
            counts = ", ".join(f"{r} {st['inputs']}" for r, st in stats.items())
            print(
                f"{i + 1} inputs ({counts}), {time.perf_counter() - start:.0f} s, {len(found)} found",
                flush=True,
            )
    return n


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--n", type=int, default=100_000, help="mutated inputs in all (shared by the readers)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--time-limit", type=float, default=10.0, help="seconds per input before a hang")
    parser.add_argument("--out", type=Path, default=None, help="write the figures as JSON here")
    parser.add_argument(
        "--workdir", type=Path, default=None, help="scratch folder (default: a temporary one)"
    )
    parser.add_argument("--crashes", type=Path, default=Path("fuzz-crashes"), help="where failing inputs go")
    args = parser.parse_args(argv)
    import logging

    logging.getLogger("spinefuse").setLevel(logging.ERROR)
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="spinefuse-fuzz-"))
    result = fuzz(args.n, args.seed, workdir, args.crashes, args.time_limit)
    for reader, st in result["readers"].items():
        rate = st["inputs"] / st["seconds"] if st["seconds"] else 0.0
        print(
            f"{reader:8s} {st['inputs']:7d} inputs: {st['session']} opened, {st['refused']} refused "
            f"(SpinefuseError), {st['crash']} crashes, {st['hang']} hangs; {rate:.0f} inputs/s"
        )
    print(
        f"total {result['inputs']} inputs in {result['wall_s']} s, {len(result['found'])} crash(es)/hang(s)"
    )
    if args.out:
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    if args.workdir is None:
        shutil.rmtree(workdir, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
