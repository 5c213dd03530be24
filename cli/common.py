"""Pieces every command shares: recording options, error mapping, consoles, progress bars."""

from __future__ import annotations

import functools
import inspect
import json
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, TypeVar

import typer
from rich.console import Console

from spinefuse.errors import SpinefuseError

if TYPE_CHECKING:  # imported where used: `--help` and start-up stay free of numpy and the readers
    from rich.progress import Progress

    from spinefuse.io import OpenOptions
    from spinefuse.progress import CountProgress, StageProgress

console = Console(highlight=False)
err_console = Console(stderr=True, highlight=False)

EXIT_ERROR = 1
EXIT_INVALID = 2


@contextmanager
def user_errors() -> Iterator[None]:
    """Turn library errors into one line on stderr and a non-zero exit."""
    try:
        yield
    except SpinefuseError as exc:
        err_console.print(f"Error: {exc}", markup=False, soft_wrap=True)
        raise typer.Exit(EXIT_ERROR) from None


def progress_bar() -> Progress:
    """The bar every long command shows (cleared when done)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
        transient=True,
    )


def stage_task(bar: Progress, first: str, *, visible: bool = True) -> StageProgress:
    """A task on `bar` showing `first` until the work names its stage; returns the
    ``progress(stage, done, total)`` callback that moves it (and shows it, when added hidden)."""
    task = bar.add_task(first, total=None, visible=visible)

    def update(stage: str, done: int, total: int) -> None:
        bar.update(task, description=stage, completed=done, total=total, visible=True)

    return update


def count_task(bar: Progress, description: str) -> CountProgress:
    """A task on `bar` named `description`; returns the ``progress(done, total)`` callback that moves it."""
    task = bar.add_task(description, total=None)

    def update(done: int, total: int) -> None:
        bar.update(task, completed=done, total=total)

    return update


@contextmanager
def stage_bar(first: str) -> Iterator[StageProgress]:
    """`progress_bar` with one `stage_task`: yields its ``progress(stage, done, total)`` callback."""
    with progress_bar() as bar:
        yield stage_task(bar, first)


@contextmanager
def count_bar(description: str) -> Iterator[CountProgress]:
    """`progress_bar` with one `count_task`: yields its ``progress(done, total)`` callback."""
    with progress_bar() as bar:
        yield count_task(bar, description)


def dataset_key(dataset: str) -> int | str:
    """A manifest dataset as given on the command line: a number ('2') as the int, else the name."""
    return int(dataset) if dataset.isdigit() else dataset


def print_json(doc: Any) -> None:
    sys.stdout.write(json.dumps(doc, indent=2, default=str) + "\n")


TimeBaseOpt = Annotated[
    str | None,
    typer.Option(
        "--time-base", help="Time base: 'log' (receive time, the default) or 'header' (header.stamp)."
    ),
]
TopicOpt = Annotated[str | None, typer.Option(help="Topic to use for this role (overrides detection).")]
TfOpt = Annotated[str | None, typer.Option(help="Child frame of the probe in /tf.")]
MappingOpt = Annotated[
    Path | None,
    typer.Option(
        "--mapping", help="Mapping file (JSON, data_schema/mapping.schema.json) with role overrides."
    ),
]
FormatOpt = Annotated[
    str | None, typer.Option("--format", help="Force a reader: mcap, rosbag1, rosbag2, plus, csv.")
]


def open_options(time_base: str | None, mapping: Path | None, **overrides: Any) -> OpenOptions:
    """Options from a mapping file (if any) with command-line overrides on top."""
    if time_base is not None and time_base.lower() not in ("log", "header"):
        raise typer.BadParameter(
            f"time base must be 'log' or 'header', not {time_base!r}", param_hint="--time-base"
        )
    from spinefuse.io import OpenOptions, load_mapping

    base = load_mapping(mapping) if mapping is not None else OpenOptions()
    return base.merged(time_base=time_base.lower() if time_base else None, **overrides)


RECORDING_OPTIONS: dict[str, Any] = {
    "time_base": TimeBaseOpt,
    "pose_topic": TopicOpt,
    "wrench_topic": TopicOpt,
    "frames_topic": TopicOpt,
    "probability_topic": TopicOpt,
    "tf_child_frame": TfOpt,
    "mapping": MappingOpt,
}
"""The options of every command that opens a recording (`recording_options` adds them)."""


@dataclass(frozen=True)
class RecordingOptions:
    """What the user gave of `RECORDING_OPTIONS`; `open_options()` turns it into `OpenOptions`."""

    time_base: str | None = None
    pose_topic: str | None = None
    wrench_topic: str | None = None
    frames_topic: str | None = None
    probability_topic: str | None = None
    tf_child_frame: str | None = None
    mapping: Path | None = None

    def open_options(self) -> OpenOptions:
        """The mapping file's options (if any) with the command-line ones on top."""
        roles = {k: v for k, v in asdict(self).items() if k not in ("time_base", "mapping")}
        return open_options(self.time_base, self.mapping, **roles)


Command = TypeVar("Command", bound=Callable[..., None])


def recording_options(command: Command) -> Command:
    """Give a command the shared recording options (`RECORDING_OPTIONS`, after its own); it receives
    them as one keyword argument, ``reading: RecordingOptions``."""
    signature = inspect.signature(command, eval_str=True)
    own = [p for p in signature.parameters.values() if p.name != "reading"]
    added = [
        inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=None, annotation=annotation)
        for name, annotation in RECORDING_OPTIONS.items()
    ]

    @functools.wraps(command)
    def wrapper(*args: Any, **kwargs: Any) -> None:
        given = {name: kwargs.pop(name, None) for name in RECORDING_OPTIONS}
        command(*args, reading=RecordingOptions(**given), **kwargs)

    wrapper.__signature__ = signature.replace(parameters=own + added)  # type: ignore[attr-defined]
    wrapper.__annotations__ = {p.name: p.annotation for p in own + added} | {"return": None}
    return wrapper  # type: ignore[return-value]


RecordingArg = Annotated[
    Path,
    typer.Argument(help="Recording: MCAP, ROS 1 .bag, ROS 2 bag folder or .db3, PLUS .mha/.mhd, or CSV."),
]
ModelsOpt = Annotated[
    Path | None,
    typer.Option(
        "--models",
        help="Model bundle folder (bundle.json). Default: the first bundle at $SPINEFUSE_MODELS, "
        "~/.cache/spinefuse/models (made by `spinefuse train default`), else the one shipped with spinefuse.",
    ),
]
StrideOpt = Annotated[int, typer.Option(help="Score every N-th frame; the rest are interpolated.")]
ForceConventionOpt = Annotated[
    str,
    typer.Option(
        "--force-convention",
        help="Sign convention of the along-spine force: 'auto' (decided from the recording's physics, or "
        "its metadata's sensor.force_convention), 'reaction' (the force of the tissue on the probe) or "
        "'applied' (the force of the probe on the tissue).",
    ),
]
BackendOpt = Annotated[
    str,
    typer.Option(
        "--backend",
        help="Frame CNN backend: auto (torch on a CUDA GPU; on the CPU the first installed of openvino, "
        "onnxruntime, torch), torch, openvino or onnxruntime. A missing package falls back to the next.",
    ),
]
PrecisionOpt = Annotated[
    str,
    typer.Option(
        "--precision",
        help="Frame CNN precision: fp32, or int8 (the bundle's int8 model from `spinefuse train quantize`, "
        "else the export cache's; openvino or onnxruntime only). Without one it runs fp32 and says why.",
    ),
]
RelianceOpt = Annotated[
    bool, typer.Option(help="Measure which modality the fusion relied on (two extra passes).")
]
