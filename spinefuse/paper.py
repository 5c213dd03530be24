"""The source paper's published facts, in one place: Tirindelli et al., "Force-Ultrasound Fusion".

Every number the paper states that spinefuse uses as a default or prints beside its own results lives here,
each cited by the table or section it comes from; configs, tables and reports import them. Nothing here is
measured by spinefuse: these are the paper's values (and, where named, those of the authors' public code,
mariatirindelli/FacetJointNavigation). Sections refer to the paper as summarised in the project's design
notes (the method: acquisition, force signal, ultrasound signal, CNNs, fusion, scoring, facets).
"""

from __future__ import annotations

from types import MappingProxyType
from typing import NamedTuple


def _ms(mean: float, std: float, digits: int) -> str:
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


# --- Table I: acquisition ------------------------------------------------------------------------------


class Acquisition(NamedTuple):
    """One dataset of the paper's Table I: who was scanned and how."""

    dataset: int
    subjects: int
    data: str
    probe: str
    depth_cm: float
    setpoints_n: tuple[float, ...]
    """Contact-force set points [N]."""
    speeds_mm_s: tuple[float, ...]
    """Scan speeds [mm/s]."""


TABLE_I: tuple[Acquisition, ...] = (
    Acquisition(1, 19, "B-mode, linear", "transverse", 4.0, (2.0,), (20.0,)),
    Acquisition(2, 13, "B-mode + force", "transverse", 4.0, (2.0, 10.0, 15.0), (12.0, 20.0, 40.0)),
    Acquisition(3, 19, "B-mode, convex", "paramedian-sagittal", 7.0, (2.0,), (5.0,)),
)
"""Table I: the three datasets (1: frame CNN, 2: fusion, 3: facets)."""


def table_i(dataset: int) -> Acquisition:
    """The Table I row of `dataset` (1, 2 or 3)."""
    for row in TABLE_I:
        if row.dataset == dataset:
            return row
    raise KeyError(f"the paper's Table I has no dataset {dataset}")


class Split(NamedTuple):
    """How a dataset's subjects were split (subject level)."""

    train: int
    val: int
    test: int


SPLITS: MappingProxyType[int, Split] = MappingProxyType({1: Split(12, 3, 4), 2: Split(7, 2, 4)})
"""CNN section (Dataset 1: 15 training subjects, 12 train / 3 val, 4 test) and fusion section (Dataset 2:
9 subjects, 7 train / 2 val; the other 4 are test subjects)."""


class SetpointRule(NamedTuple):
    """The acquisition section's set-point rule: `low_n` below `bmi_threshold`, `high_n` from it, at the
    optimal speed."""

    bmi_threshold: float
    """BMI [kg/m²] from which the higher set point is used."""
    low_n: float
    high_n: float
    optimal_speed_mm_s: float
    """The scan speed [mm/s] of the test sessions."""

    @property
    def text(self) -> str:
        """'10 N below BMI 23, 15 N from 23'."""
        t = f"{self.bmi_threshold:g}"
        return f"{self.low_n:g} N below BMI {t}, {self.high_n:g} N from {t}"


SETPOINT_RULE = SetpointRule(bmi_threshold=23.0, low_n=10.0, high_n=15.0, optimal_speed_mm_s=20.0)
"""Acquisition section: 10 N if BMI < 23, 15 N above, 20 mm/s (the paper's optimal parameters)."""


# --- Signal filters ------------------------------------------------------------------------------------


class ForceFilterSettings(NamedTuple):
    """The force filters as stated: Butterworth low-passes of `order`; the one at `drift_cutoff` is
    subtracted as drift, the one at `lowpass_cutoff` smooths. Hz on the time axis, or fractions of Nyquist
    when `normalised`."""

    order: int
    drift_cutoff: float
    lowpass_cutoff: float
    normalised: bool = False


class LowpassSettings(NamedTuple):
    """A Butterworth low-pass of `order` at `lowpass_cutoff`: Hz on the time axis, or a fraction of Nyquist
    when `normalised`."""

    order: int
    lowpass_cutoff: float
    normalised: bool = False


FORCE_FILTER = ForceFilterSettings(order=2, drift_cutoff=0.05, lowpass_cutoff=0.3)
"""Force-signal section: drift = 2nd-order Butterworth low-pass at 0.05 Hz, subtracted; then a 2nd-order
Butterworth low-pass at 0.3 Hz."""
US_FILTER = LowpassSettings(order=2, lowpass_cutoff=0.3)
"""Ultrasound-signal section: the per-frame probability low-passed by a 2nd-order Butterworth at 0.3 Hz."""
AUTHORS_FORCE_FILTER = ForceFilterSettings(order=2, drift_cutoff=0.01, lowpass_cutoff=0.05, normalised=True)
"""The authors' public code: `butter(2, Wn)` + `filtfilt` with Wn = 0.01 (drift) and 0.05 of Nyquist."""
AUTHORS_US_FILTER = LowpassSettings(order=2, lowpass_cutoff=0.05, normalised=True)
"""The authors' public code: `butter(2, 0.05)` + `filtfilt` on the probabilities."""
AUTHORS_PAIRING_RATE_HZ = 30.0
"""The authors' public code pairs the force with the image stream at its 30 fps."""


# --- Table II / III: frame CNNs ------------------------------------------------------------------------


class Accuracy(NamedTuple):
    """A cross-validation accuracy as published: mean ± std (fraction in [0, 1])."""

    mean: float
    std: float

    def text(self, digits: int = 3) -> str:
        """'0.817 ± 0.118' (with `digits` decimals)."""
        return _ms(self.mean, self.std, digits)


TABLE_II: MappingProxyType[str, MappingProxyType[str, Accuracy]] = MappingProxyType(
    {
        arch: MappingProxyType({"random": random, "finetune": finetune, "last-layer": last_layer})
        for arch, random, finetune, last_layer in (
            ("resnet18", Accuracy(0.817, 0.118), Accuracy(0.929, 0.006), Accuracy(0.600, 0.02)),
            ("densenet121", Accuracy(0.878, 0.047), Accuracy(0.890, 0.014), Accuracy(0.577, 0.006)),
            ("vgg11_bn", Accuracy(0.635, 0.15), Accuracy(0.878, 0.055), Accuracy(0.63, 0.03)),
        )
    }
)
"""Table II: 5-fold cross-validation frame accuracy per architecture and training mode ('random': random
init; 'finetune': ImageNet init, all layers; 'last-layer': ImageNet init, last layer only)."""
CV_FOLDS = 5
"""CNN section: 5-fold cross-validation over the train + val subjects of Dataset 1."""


class HeldOutResult(NamedTuple):
    """Table III: the best CNN on the test subjects."""

    architecture: str
    mode: str
    accuracy: float
    n_frames: int


TABLE_III = HeldOutResult(architecture="resnet18", mode="finetune", accuracy=0.938, n_frames=1392)
"""Table III: ResNet18 fine-tuned on the 4 test subjects of Dataset 1, accuracy 0.938 over n = 1,392 frames
(696 per class)."""


def table_ii_dict() -> dict[str, dict[str, list[float]]]:
    """Table II as plain JSON data: architecture → mode → [mean, std]."""
    return {arch: {mode: list(acc) for mode, acc in modes.items()} for arch, modes in TABLE_II.items()}


# --- Table IV: level localisation ----------------------------------------------------------------------


class LevelResult(NamedTuple):
    """One method's row of the paper's Table IV: correct / levels and distance mean ± std [mm]."""

    n_correct: int
    n_levels: int
    distance_mean_mm: float
    distance_std_mm: float

    @property
    def correct_text(self) -> str:
        """'18/20'."""
        return f"{self.n_correct}/{self.n_levels}"

    @property
    def distance_text(self) -> str:
        """'5.97 ± 5.91' [mm]."""
        return _ms(self.distance_mean_mm, self.distance_std_mm, 2)


TABLE_IV: MappingProxyType[str, LevelResult] = MappingProxyType(
    {
        "force": LevelResult(18, 20, 5.97, 5.91),
        "us": LevelResult(16, 20, 3.22, 3.07),
        "fusion": LevelResult(20, 20, 3.47, 2.78),
    }
)
"""Table IV: 5 unseen subjects, 20 levels; a level is correct when its overlap with the label exceeds 0.5;
distance between predicted and labelled level [mm]. Methods in the paper's order."""
TABLE_IV_SUBJECTS = 5
"""Table IV's unseen test subjects (4 lumbar levels each: 20 levels)."""
OVERLAP_THRESHOLD = 0.5
"""Scoring section: a level is correctly classified when the overlap exceeds 0.5."""


# --- Facet application ---------------------------------------------------------------------------------


class FacetResult(NamedTuple):
    """The facet section's result: planes within / beyond the clinical threshold, error mean ± std [mm]."""

    n: int
    within: int
    within_mean_mm: float
    within_std_mm: float
    beyond: int
    beyond_mean_mm: float
    beyond_std_mm: float
    threshold_mm: float

    @property
    def within_text(self) -> str:
        """'37/40 at 2.08 ± 2.63 mm'."""
        return f"{self.within}/{self.n} at {_ms(self.within_mean_mm, self.within_std_mm, 2)} mm"

    @property
    def beyond_text(self) -> str:
        """'3 at 8.43 ± 8.98 mm'."""
        return f"{self.beyond} at {_ms(self.beyond_mean_mm, self.beyond_std_mm, 2)} mm"


FACETS = FacetResult(
    n=40,
    within=37,
    within_mean_mm=2.08,
    within_std_mm=2.63,
    beyond=3,
    beyond_mean_mm=8.43,
    beyond_std_mm=8.98,
    threshold_mm=5.0,
)
"""Facet section: 4 test subjects × 5 vertebrae × 2 facets = 40 planes; 37 within 5 mm of the labelled
plane (< 5 mm is clinically effective) at 2.08 ± 2.63 mm, the other 3 at 8.43 ± 8.98 mm."""
