"""How frames are scored: the config is validated, its default stride is the documented one."""

from __future__ import annotations

import pytest

from spinefuse.errors import ConfigError
from spinefuse.models.scoring_config import DEFAULT_STRIDE, ScoringConfig


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match="stride"):
        ScoringConfig(stride=0)
    with pytest.raises(ConfigError, match="batch_size"):
        ScoringConfig(batch_size=0)
    assert ScoringConfig().stride == DEFAULT_STRIDE
