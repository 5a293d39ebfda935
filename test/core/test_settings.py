"""Settings beside the config fields: one range per field, checked by the dataclass itself."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import pytest

from loopgnn_ros.core.detector import DetectorConfig
from loopgnn_ros.core.features import EXTRACTOR_NAMES
from loopgnn_ros.core.scoring import SCORER_NAMES
from loopgnn_ros.core.settings import Setting, collect_settings, setting, validate
from loopgnn_ros.core.verify import VERIFY_METHODS, VerificationConfig


@dataclass(frozen=True)
class _Inner:
    ratio: float = setting(0.5, "a fraction", low=0.0, high=1.0)

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class _Outer:
    count: int = setting(3, "how many", low=1)
    mode: str = setting("a", "which", choices=("a", "b"))
    inner: _Inner = field(default_factory=_Inner)

    def __post_init__(self) -> None:
        validate(self)


def test_validate_names_the_field_and_what_it_allows() -> None:
    with pytest.raises(ValueError, match=r"^count=0 is out of range \[1, inf\)$"):
        _Outer(count=0)
    with pytest.raises(ValueError, match=r"^mode='c' is not one of a, b$"):
        _Outer(mode="c")
    with pytest.raises(ValueError, match=r"ratio=nan is out of range \[0, 1\]"):
        _Inner(ratio=math.nan)
    assert _Outer(count=10**9, mode="b").inner.ratio == 0.5


def test_ranges_read_as_intervals() -> None:
    assert Setting("x", 16, 16384).range_text() == "[16, 16384]"
    assert Setting("x", 0.0, math.inf, low_open=True, high_open=True).range_text() == "(0, inf)"
    assert Setting("x", low=0.0).range_text() == "[0, inf)"
    assert Setting("x", 0.5, 0.999999).range_text() == "[0.5, 0.999999]"
    open_unit = Setting("x", 0.0, 1.0, low_open=True, high_open=True)
    assert not open_unit.allows(0.0) and open_unit.allows(0.5) and not open_unit.allows(1.0)
    assert not Setting("x", 0.0, math.inf, high_open=True).allows(math.inf)


def test_collect_settings_lists_nested_fields_by_dotted_name() -> None:
    assert list(collect_settings(_Outer)) == ["count", "mode", "inner.ratio"]
    specs = collect_settings(DetectorConfig)
    assert specs["extractor"].choices == EXTRACTOR_NAMES
    assert specs["scorer"].choices == SCORER_NAMES
    assert specs["verification.method"].choices == tuple(VERIFY_METHODS)
    assert specs["verification.confidence"].range_text() == "[0.5, 0.999999]"
    with pytest.raises(KeyError, match="plain"):

        @dataclass(frozen=True)
        class _Bare:
            plain: int = 1

        collect_settings(_Bare)


def test_a_default_outside_its_own_range_fails_at_class_definition() -> None:
    with pytest.raises(ValueError, match="default=5 is out of range"):
        setting(5, "bad", low=0, high=1)


def test_core_configs_check_their_ranges() -> None:
    with pytest.raises(ValueError, match="confidence"):
        VerificationConfig(confidence=1.0)
    with pytest.raises(ValueError, match="max_keypoints"):
        DetectorConfig(max_keypoints=8)
    with pytest.raises(ValueError, match="scorer"):
        DetectorConfig(scorer="magic")
