"""The choice on the validation recordings: the source is kept unless validation strictly prefers a change,
and a candidate whose fusion agrees on fewer levels than the source's is not eligible."""

from __future__ import annotations

from spinefuse.train.adapt.choice import choose


def _figures(us: int, fusion: int, check: int, frames: float, n: int = 0) -> dict[str, float]:
    return {
        "frames": n,
        "us_levels_agreeing": us,
        "fusion_levels_agreeing": fusion,
        "us_signal_check_passed": check,
        "pseudo_levels": 10,
        "recordings": 2,
        "frame_agreement": frames,
    }


def test_choice_keeps_the_source_unless_validation_strictly_prefers_a_change() -> None:
    tie = {"source": _figures(6, 9, 2, 0.8), "frame CNN": _figures(6, 9, 2, 0.8)}
    assert choose(tie)[0] == "source"
    better = {
        "source": _figures(6, 9, 1, 0.8),
        "frame CNN": _figures(8, 9, 2, 0.7),
        "frame CNN + US localiser": _figures(8, 9, 2, 0.7),  # no better than the simpler candidate
    }
    name, why = choose(better)
    assert name == "frame CNN" and "US-only 8/10 levels agreeing" in why
    # frame agreement breaks ties only by more than √(p(1 − p)/n): √(0.8 · 0.2 / 100) = 0.04
    noise = {"source": _figures(6, 9, 2, 0.80, 100), "frame CNN": _figures(6, 9, 2, 0.83, 100)}
    assert choose(noise)[0] == "source"
    noise["frame CNN"] = _figures(6, 9, 2, 0.85, 100)
    assert choose(noise)[0] == "frame CNN"
    worse_fusion = {"source": _figures(6, 9, 2, 0.8), "frame CNN": _figures(10, 8, 2, 0.9)}
    name, why = choose(worse_fusion)
    assert name == "source" and "not eligible" in why and "agrees on 8 levels" in why
