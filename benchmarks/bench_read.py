"""Reading benchmark: the spinefuse MCAP reader against bare `mcap` iteration of the same file.

Measures (see benchmarks/README.md for the reasoning and the targets):

1. throughput: `open_session` + touching every frame vs `mcap.reader.make_reader(...).iter_messages()`
   touching the same bytes, alternating in one run, best of `--repeat` (target ratio <= 1.5);
2. memory: peak RSS of a fresh subprocess that opens and streams the long vs the short session
   (target ratio <= 1.3), with the RSS of bare imports and of bare `mcap` iteration for reference;
3. wrench decode: the vectorised `decode_vectors` path vs rosbags `deserialize_cdr` per message.

Usage: python benchmarks/bench_read.py [--seconds 60] [--out results.json] [--repeat 3] [--workdir DIR]
It is a measurement, not a test: it exits 0 whether or not the targets are met.
"""

from __future__ import annotations

import argparse
import datetime as dt
import gc
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

# --- the generated session ------------------------------------------------------------------------------
WIDTH, HEIGHT = 800, 600  # mono8 frames of HEIGHT rows × WIDTH columns
FPS, WRENCH_HZ, POSE_HZ = 30, 500, 100
SHORT_SECONDS = 10
SEED = 20261213
GENERATOR_VERSION = 1  # bump when the content changes, so cached files are regenerated
T0_NS = 1_797_120_000 * 1_000_000_000  # 2026-12-13 UTC
N_BASE_IMAGES = 4

TARGET_THROUGHPUT = 1.5
TARGET_MEMORY = 1.3

FRAMES_TOPIC = "/spinefuse/frames"
WRENCH_TOPIC = "/spinefuse/wrench"
WRENCH_TYPE = "geometry_msgs/msg/WrenchStamped"


def _speckle_bases(rng: np.random.Generator) -> list[npt.NDArray[np.uint8]]:
    """A few B-mode-like images: Rayleigh speckle, depth attenuation, a bright band and its shadow."""
    depth = np.linspace(1.0, 0.35, HEIGHT)[:, None]
    bases = []
    for k in range(N_BASE_IMAGES):
        speckle = rng.rayleigh(scale=1.0, size=(HEIGHT, WIDTH))
        tissue = 60.0 * speckle * depth
        band = 220 + 40 * k
        tissue[band : band + 18, 150:650] += 120.0  # lamina-like echo
        tissue[band + 18 :, 150:650] *= 0.35  # acoustic shadow below it
        bases.append(np.clip(tissue, 0, 255).astype(np.uint8))
    return bases


def session_path(workdir: Path, seconds: int) -> Path:
    return workdir / f"bench_{seconds}s_{WIDTH}x{HEIGHT}_v{GENERATOR_VERSION}.mcap"


def generate_session(path: Path, seconds: int) -> dict[str, Any]:
    """Write a `seconds`-long session with SessionWriter, messages interleaved in time order."""
    from spinefuse.io.writer import SessionWriter

    rng = np.random.default_rng(SEED + seconds)
    bases = _speckle_bases(rng)
    n_frames, n_wrench, n_pose = seconds * FPS, seconds * WRENCH_HZ, seconds * POSE_HZ
    t_frames = T0_NS + np.round(np.arange(n_frames) * (1e9 / FPS)).astype(np.int64)
    t_wrench = T0_NS + np.arange(n_wrench, dtype=np.int64) * (1_000_000_000 // WRENCH_HZ)
    t_pose = T0_NS + np.arange(n_pose, dtype=np.int64) * (1_000_000_000 // POSE_HZ)

    tw = (t_wrench - T0_NS) / 1e9
    force = np.column_stack(
        [
            0.3 * np.sin(2 * np.pi * 0.7 * tw),
            0.2 * np.cos(2 * np.pi * 0.5 * tw),
            15.0 + 1.5 * np.sin(2 * np.pi * 0.25 * tw),
        ]
    )
    force += rng.normal(0.0, 0.05, force.shape)
    torque = rng.normal(0.0, 0.01, (n_wrench, 3))
    tp = (t_pose - T0_NS) / 1e9
    position = np.column_stack(
        [
            0.45 + 0.002 * np.sin(2 * np.pi * 0.1 * tp),
            0.020 * tp - 0.3,
            0.25 + 0.003 * np.sin(2 * np.pi * 0.25 * tp),
        ]
    )
    half = 0.02 * np.sin(2 * np.pi * 0.05 * tp)
    quat = np.column_stack([np.sin(half), np.zeros(n_pose), np.zeros(n_pose), np.cos(half)])  # x y z w

    metadata = {
        "schema_version": 1,
        "subject_id": "bench",
        "session_id": f"bench-{seconds}s",
        "simulated": True,
        "simulator": {
            "name": "benchmarks/bench_read.py",
            "version": str(GENERATOR_VERSION),
            "seed": SEED + seconds,
        },
    }
    started = time.perf_counter()
    wi = pi = 0
    with SessionWriter(path, metadata=metadata) as writer:
        for i in range(n_frames):
            # the wrench and pose samples up to this frame, then the frame: the order a recorder sees
            wj = int(np.searchsorted(t_wrench, t_frames[i], side="right"))
            pj = int(np.searchsorted(t_pose, t_frames[i], side="right"))
            if wj > wi:
                writer.write_wrench(t_wrench[wi:wj], force[wi:wj], torque[wi:wj])
            if pj > pi:
                writer.write_pose(t_pose[pi:pj], position[pi:pj], quat[pi:pj])
            wi, pi = wj, pj
            shift = (i * 7) % WIDTH
            writer.write_frame(int(t_frames[i]), np.roll(bases[i % N_BASE_IMAGES], shift, axis=1))
        if wi < n_wrench:
            writer.write_wrench(t_wrench[wi:], force[wi:], torque[wi:])
        if pi < n_pose:
            writer.write_pose(t_pose[pi:], position[pi:], quat[pi:])
    return {
        "seconds": seconds,
        "generated": True,
        "generate_s": time.perf_counter() - started,
        "frames": n_frames,
        "wrench": n_wrench,
        "pose": n_pose,
    }


def ensure_session(workdir: Path, seconds: int, regenerate: bool) -> tuple[Path, dict[str, Any]]:
    path = session_path(workdir, seconds)
    if path.exists() and not regenerate:
        info: dict[str, Any] = {"seconds": seconds, "generated": False, "generate_s": None}
    else:
        print(f"generating {path.name} ...", flush=True)
        info = generate_session(path, seconds)
        print(f"  {info['generate_s']:.1f} s", flush=True)
    info.update(path=str(path), size_mb=path.stat().st_size / 1e6)
    return path, info


# --- throughput -----------------------------------------------------------------------------------------
def warm_page_cache(path: Path) -> None:
    """Read the file once so that both sides are timed from the page cache."""
    with path.open("rb", buffering=0) as f:
        while f.read(64 << 20):
            pass


def read_spinefuse(path: Path) -> tuple[int, int]:
    """(a) open_session, then one pixel per row (column 0) of every frame. Returns (frames, checksum)."""
    from spinefuse.io import open_session

    session = open_session(path)
    assert session.frames is not None
    n = checksum = 0
    for frame in session.frames:
        checksum += int(frame.image[:, 0].sum())
        n += 1
    return n, checksum


def open_only(path: Path) -> tuple[int, int]:
    """open_session alone: the scan, the pose/wrench decode and the first frame (for the frame shape)."""
    from spinefuse.io import open_session

    session = open_session(path)
    return (len(session.frames) if session.frames is not None else 0), 0


def read_bare_mcap(path: Path) -> tuple[int, int]:
    """(b) bare mcap iteration; for frame messages the same pixel per row, read from the raw payload.

    sensor_msgs/Image puts `data` last, so the pixels are the payload's final HEIGHT*WIDTH bytes.
    The default log-time order is kept: with `log_time_order=False` mcap 1.6 queues every chunk's messages
    before yielding the first (an insert-order deque), which is slower and holds the whole file in memory.
    """
    from mcap.reader import make_reader

    n = checksum = 0
    size = HEIGHT * WIDTH
    with path.open("rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            if channel.topic == FRAMES_TOPIC:
                data = message.data
                pixels = np.frombuffer(data, dtype=np.uint8, count=size, offset=len(data) - size)
                checksum += int(pixels[::WIDTH].sum())
                n += 1
    return n, checksum


def read_raw(path: Path) -> tuple[int, int]:
    """The floor: the file's bytes read once in 4 MiB blocks into one buffer, nothing parsed."""
    buf = bytearray(4 << 20)
    total = 0
    with path.open("rb", buffering=0) as f:
        while n := f.readinto(buf):
            total += n
    return 0, total


def time_alternating(
    sides: dict[str, Callable[[Path], tuple[int, int]]], path: Path, repeat: int
) -> dict[str, Any]:
    """Run each side `repeat` times, alternating (and rotating which goes first); best and all times."""
    names = list(sides)
    times: dict[str, list[float]] = {name: [] for name in names}
    results: dict[str, tuple[int, int]] = {}
    for r in range(repeat):
        for name in names[r % len(names) :] + names[: r % len(names)]:
            gc.collect()
            started = time.perf_counter()
            results[name] = sides[name](path)
            times[name].append(time.perf_counter() - started)
    return {
        "best_s": {n: min(t) for n, t in times.items()},
        "all_s": times,
        "frames": {n: results[n][0] for n in names},
        "checksum": {n: results[n][1] for n in names},
    }


def bench_throughput(path: Path, size_mb: float, repeat: int) -> dict[str, Any]:
    warm_page_cache(path)
    read_spinefuse(path)  # warm-up: imports, typestore compilation
    read_bare_mcap(path)
    sides: dict[str, Callable[[Path], tuple[int, int]]] = {
        "spinefuse": read_spinefuse,
        "bare_mcap": read_bare_mcap,
        "open_only": open_only,
        "raw_read": read_raw,
    }
    run = time_alternating(sides, path, repeat)
    best = run["best_s"]
    ratio = best["spinefuse"] / best["bare_mcap"]
    checksums_agree = run["checksum"]["spinefuse"] == run["checksum"]["bare_mcap"]
    return {
        "spinefuse_s": best["spinefuse"],
        "bare_mcap_s": best["bare_mcap"],
        "open_only_s": best["open_only"],
        "raw_read_s": best["raw_read"],
        "spinefuse_frames_s": best["spinefuse"] - best["open_only"],
        "spinefuse_mb_per_s": size_mb / best["spinefuse"],
        "bare_mcap_mb_per_s": size_mb / best["bare_mcap"],
        "frames": run["frames"]["spinefuse"],
        "ratio": ratio,
        "target": TARGET_THROUGHPUT,
        "met": ratio <= TARGET_THROUGHPUT,
        "checksums_agree": checksums_agree,
        "all_s": run["all_s"],
    }


# --- memory ---------------------------------------------------------------------------------------------
_START = "import time as _time\n_T0 = _time.perf_counter()\n"
_PEAK = """
import json, resource
def _hwm():
    for line in open('/proc/self/status'):
        if line.startswith('VmHWM:'):
            return int(line.split()[1])
    return None
print('PEAK ' + json.dumps({'ru_maxrss_kib': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                            'vm_hwm_kib': _hwm(), 'wall_s': _time.perf_counter() - _T0}))
"""
_SNIPPETS = {
    "import_spinefuse": "import spinefuse\n",
    "import_reader": "import spinefuse.io, spinefuse.io.mcap, mcap.reader\n",
    # what open_session imports whatever the format (it loads every reader module)
    "import_all_readers": "import spinefuse.io, spinefuse.io.mcap, spinefuse.io.csv, spinefuse.io.plus, "
    "spinefuse.io.rosbag\n",
    "open_only": "import sys\nfrom spinefuse.io import open_session\ns = open_session(sys.argv[1])\n",
    "open_touch": (
        "import sys\nfrom spinefuse.io import open_session\ns = open_session(sys.argv[1])\n"
        "n = 0\nfor f in s.frames:\n    n += int(f.image[:, 0].sum())\n"
    ),
    "bare_mcap": (
        "import sys\nfrom mcap.reader import make_reader\n"
        "with open(sys.argv[1], 'rb') as f:\n"
        "    for _s, _c, m in make_reader(f).iter_messages():\n        len(m.data)\n"
    ),
}


def peak_rss(snippet: str, path: Path | None) -> dict[str, float | None]:
    """Peak RSS [MiB] of a fresh interpreter running `snippet`.

    `peak_mib` is VmHWM from /proc/self/status: the high-water mark of the child's own address space.
    `ru_maxrss` is recorded too but is not used on Linux: it is kept across fork and execve, so a child of
    this (by then large) benchmark process reports at least the parent's RSS at the fork.
    """
    args = [sys.executable, "-c", _START + _SNIPPETS[snippet] + _PEAK] + ([str(path)] if path else [])
    done = subprocess.run(args, capture_output=True, text=True, check=True)
    line = next(x for x in done.stdout.splitlines() if x.startswith("PEAK "))
    peak = json.loads(line[5:])
    hwm, maxrss = peak["vm_hwm_kib"], peak["ru_maxrss_kib"] / 1024
    hwm_mib = None if hwm is None else hwm / 1024
    peak_mib = maxrss if hwm_mib is None else hwm_mib
    return {"peak_mib": peak_mib, "vm_hwm_mib": hwm_mib, "ru_maxrss_mib": maxrss, "wall_s": peak["wall_s"]}


def bench_memory(short: Path, long: Path, seconds: tuple[int, int]) -> dict[str, Any]:
    out: dict[str, Any] = {
        "import_spinefuse": peak_rss("import_spinefuse", None),
        "import_reader": peak_rss("import_reader", None),
        "import_all_readers": peak_rss("import_all_readers", None),
    }
    for label, path in (("short", short), ("long", long)):
        out[f"open_only_{label}"] = peak_rss("open_only", path)
        out[f"open_touch_{label}"] = peak_rss("open_touch", path)
        out[f"bare_mcap_{label}"] = peak_rss("bare_mcap", path)
    mib: dict[str, float] = {k: v["peak_mib"] for k, v in out.items()}
    ratio = mib["open_touch_long"] / mib["open_touch_short"]
    base = mib["import_all_readers"]
    span = seconds[1] - seconds[0]
    out.update(
        {
            "measure": "VmHWM" if out["import_spinefuse"]["vm_hwm_mib"] is not None else "ru_maxrss",
            "ratio": ratio,
            "target": TARGET_MEMORY,
            "met": ratio <= TARGET_MEMORY,
            "growth_over_import_mib": {
                "short": mib["open_touch_short"] - base,
                "long": mib["open_touch_long"] - base,
            },
            "growth_mib_per_recorded_s": None
            if span == 0
            else (mib["open_touch_long"] - mib["open_touch_short"]) / span,
            "bare_mcap_ratio": mib["bare_mcap_long"] / mib["bare_mcap_short"],
        }
    )
    return out


# --- wrench decode --------------------------------------------------------------------------------------
def bench_wrench(path: Path, repeat: int) -> dict[str, Any]:
    from mcap.reader import make_reader

    from spinefuse.io.ros import MessageDecoder, RawTopic, decode_vectors, new_typestore, role_specs

    payloads: list[bytes] = []
    log_t: list[int] = []
    with path.open("rb") as f:
        for _schema, _channel, message in make_reader(f).iter_messages(topics=[WRENCH_TOPIC]):
            payloads.append(bytes(message.data))
            log_t.append(message.log_time)
    store = new_typestore("cdr")
    decoder = MessageDecoder(store, "cdr")
    spec = role_specs(WRENCH_TYPE, store)["wrench"]
    raw = RawTopic(
        WRENCH_TOPIC, WRENCH_TYPE, "cdr", log_t_ns=log_t, payloads=payloads, specs={"wrench": spec}
    )
    n = len(payloads)

    def vectorised() -> npt.NDArray[np.float64]:
        return decode_vectors(raw, decoder, spec).values

    def generic() -> None:
        for p in payloads:
            store.deserialize_cdr(p, WRENCH_TYPE)

    def generic_to_array() -> npt.NDArray[np.float64]:
        values = np.empty((n, 6))
        for i, p in enumerate(payloads):
            w = store.deserialize_cdr(p, WRENCH_TYPE).wrench
            values[i] = (w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z)
        return values

    fast_values = vectorised()
    agree = bool(np.array_equal(fast_values, generic_to_array()))
    best: dict[str, float] = {}
    cases: dict[str, Callable[[], Any]] = {
        "vectorised": vectorised,
        "generic": generic,
        "generic_to_array": generic_to_array,
    }
    for name, fn in cases.items():
        times = []
        for _ in range(repeat):
            gc.collect()
            started = time.perf_counter()
            fn()
            times.append(time.perf_counter() - started)
        best[name] = min(times)
    return {
        "messages": n,
        "values_agree": agree,
        "vectorised_us_per_msg": best["vectorised"] / n * 1e6,
        "generic_deserialize_us_per_msg": best["generic"] / n * 1e6,
        "generic_to_array_us_per_msg": best["generic_to_array"] / n * 1e6,
        "speedup": best["generic"] / best["vectorised"],
    }


# --- report ---------------------------------------------------------------------------------------------
def machine() -> dict[str, Any]:
    from importlib.metadata import PackageNotFoundError, version

    def installed(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return "?"

    return {
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": platform.processor(),
        "python": platform.python_version(),
        **{name: installed(name) for name in ("numpy", "mcap", "rosbags", "spinefuse")},
    }


def print_report(res: dict[str, Any]) -> None:
    m = res["machine"]
    print(f"\nmachine: {m['cpu_count']} cpus, {m['platform']}, python {m['python']}")
    for s in res["sessions"]:
        gen = f"generated in {s['generate_s']:.1f} s" if s["generated"] else "cached"
        print(f"session {s['seconds']:>3} s: {s['size_mb']:8.1f} MB ({gen})")
    print(f"\nthroughput (best of {res['repeat']}; one pixel per row of every frame in both)")
    print(
        f"  {'session':>8} {'spinefuse s':>12} {'open s':>8} {'bare mcap s':>12} {'raw read s':>11} "
        f"{'ratio':>7} {'target':>7}"
    )
    for label, t in res["throughput"].items():
        print(
            f"  {label:>8} {t['spinefuse_s']:12.3f} {t['open_only_s']:8.3f} {t['bare_mcap_s']:12.3f} "
            f"{t['raw_read_s']:11.3f} "
            f"{t['ratio']:7.2f} {'<= ' + str(t['target']):>7}  {'ok' if t['met'] else 'MISSED'}"
            + ("" if t["checksums_agree"] else "  (CHECKSUMS DIFFER)")
        )
    mem = res["memory"]
    print(f"\npeak RSS [MiB] of a fresh subprocess ({mem['measure']})")
    keys = (
        "import_spinefuse",
        "import_reader",
        "import_all_readers",
        "open_only_short",
        "open_touch_short",
        "bare_mcap_short",
        "open_only_long",
        "open_touch_long",
        "bare_mcap_long",
    )
    for key in keys:
        print(f"  {key:<18} {mem[key]['peak_mib']:8.1f}   ({mem[key]['wall_s']:.2f} s in the fresh process)")
    g = mem["growth_over_import_mib"]
    print(
        f"  ratio long/short (open+touch) {mem['ratio']:.3f} (target <= {mem['target']}) "
        f"{'ok' if mem['met'] else 'MISSED'}"
    )
    print(
        f"  growth over the imports of all readers: {g['short']:.1f} -> {g['long']:.1f} MiB"
        + (
            ""
            if mem["growth_mib_per_recorded_s"] is None
            else f" ({mem['growth_mib_per_recorded_s']:.3f} MiB per recorded second)"
        )
    )
    w = res["wrench"]
    print(
        f"\nwrench decode ({w['messages']} msgs): vectorised {w['vectorised_us_per_msg']:.2f} us/msg, "
        f"generic deserialize_cdr {w['generic_deserialize_us_per_msg']:.2f} us/msg "
        f"(+ to array {w['generic_to_array_us_per_msg']:.2f}); {w['speedup']:.0f}x"
        + ("" if w["values_agree"] else "  (VALUES DIFFER)")
    )
    print()
    for line in res["missed"]:
        print(f"TARGET MISSED: {line}")
    if not res["missed"]:
        print("all targets met")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--seconds", type=int, default=60, help="length of the long session (the short is 10 s)")
    ap.add_argument("--out", type=Path, default=None, help="write all figures as JSON here")
    ap.add_argument("--repeat", type=int, default=3, help="timing repeats (best is kept)")
    ap.add_argument(
        "--workdir",
        type=Path,
        default=Path(tempfile.gettempdir()) / "spinefuse-bench",
        help="where generated sessions are cached (default: %(default)s)",
    )
    ap.add_argument("--regenerate", action="store_true", help="regenerate the sessions even if cached")
    args = ap.parse_args(argv)
    args.workdir.mkdir(parents=True, exist_ok=True)
    repeat = max(1, args.repeat)

    short, short_info = ensure_session(args.workdir, SHORT_SECONDS, args.regenerate)
    long, long_info = ensure_session(args.workdir, args.seconds, args.regenerate)
    res: dict[str, Any] = {
        "date": dt.date.today().isoformat(),
        "machine": machine(),
        "repeat": repeat,
        "sessions": [short_info, long_info],
        "throughput": {},
    }
    for label, path, info in (("short", short, short_info), ("long", long, long_info)):
        print(f"throughput {label} ...", flush=True)
        figures = bench_throughput(path, info["size_mb"], repeat)
        res["throughput"][label] = figures | {"seconds": info["seconds"]}
    print("memory ...", flush=True)
    res["memory"] = bench_memory(short, long, (SHORT_SECONDS, args.seconds))
    print("wrench decode ...", flush=True)
    res["wrench"] = bench_wrench(long, repeat)

    missed = []
    for label, t in res["throughput"].items():
        if not t["met"]:
            missed.append(f"throughput ratio ({label}, {t['seconds']} s) {t['ratio']:.2f} > {t['target']}")
    if not res["memory"]["met"]:
        missed.append(f"memory ratio {res['memory']['ratio']:.3f} > {res['memory']['target']}")
    res["missed"] = missed
    res["targets_met"] = {
        "throughput": all(t["met"] for t in res["throughput"].values()),
        "memory": res["memory"]["met"],
    }
    print_report(res)
    if args.out:
        args.out.write_text(json.dumps(res, indent=2) + "\n")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
