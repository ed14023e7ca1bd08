"""The navigation timeout follows the sender's own fix interval (``timeout_intervals``)."""

from __future__ import annotations

import dataclasses

import pytest

from orion_daemon.can.codec import Codec
from orion_daemon.config.model import Config, InputStream
from orion_daemon.config.schema import Invalid
from orion_daemon.core.records import NavKind, NavSample
from orion_daemon.runtime.clock import VirtualClock
from orion_daemon.runtime.inputs import Inputs
from tests.harness import load_test_config


def fix(inputs: Inputs, t: float) -> None:
    """One complete position and attitude fix, received at ``t``."""
    inputs.accept(NavSample(t, NavKind.POSE, (0, 1), (0.0, 0.0)))
    inputs.accept(NavSample(t, NavKind.POSE, (2,), (0.0,)))
    inputs.accept(NavSample(t, NavKind.POSE, (3, 4, 5), (0.0, 0.0, 0.0)))


def make(cfg: Config, timeout_intervals: float, max_timeout_s: float) -> Inputs:
    stream = dataclasses.replace(
        cfg.can.nav, timeout_intervals=timeout_intervals, max_timeout_s=max_timeout_s
    )
    stream.check()
    cfg = dataclasses.replace(cfg, can=dataclasses.replace(cfg.can, nav=stream))
    return Inputs(cfg, Codec.from_config(cfg), VirtualClock())


@pytest.fixture(scope="module")
def cfg() -> Config:
    return load_test_config()


def test_shipped_nav_timeout_follows_the_fixes(cfg: Config) -> None:
    nav = cfg.can.nav
    assert (nav.timeout_s, nav.timeout_intervals, nav.max_timeout_s) == (1.0, 2.5, 3.0)


def test_one_lost_fix_of_a_1_hz_sensor_is_not_an_outage(cfg: Config) -> None:
    inputs = make(cfg, timeout_intervals=2.5, max_timeout_s=3.0)
    for k in range(20):
        fix(inputs, float(k))
    last = 19.0
    assert inputs.timeouts["nav"] == pytest.approx(2.5)
    # Fix 20 is lost: 1.9 s after fix 19 the stream is still fresh, as it would
    # not be at the fixed 1 s.
    assert not inputs.stale("nav", last + 1.9)
    assert inputs.stale("nav", last + 2.6)  # two lost: an outage
    nav = [name for name in inputs.stale_frames(last + 2.6) if name.startswith("NAV_")]
    assert nav == ["NAV_POS_XY", "NAV_POS_Z", "NAV_ATTITUDE", "NAV_VELOCITY"]
    assert [n for n in inputs.stale_frames(last + 1.9) if n.startswith("NAV_")] == [
        "NAV_VELOCITY"  # never sent (no DVL): missing, but optional
    ]


def test_a_5_hz_sensor_keeps_the_configured_timeout(cfg: Config) -> None:
    inputs = make(cfg, timeout_intervals=2.5, max_timeout_s=3.0)
    for k in range(40):
        fix(inputs, 0.2 * k)
    assert inputs.timeouts["nav"] == 1.0
    last = 0.2 * 39
    assert not inputs.stale("nav", last + 0.99)
    assert inputs.stale("nav", last + 1.01)


def test_the_paced_timeout_is_capped_and_a_lost_fix_does_not_move_it(cfg: Config) -> None:
    inputs = make(cfg, timeout_intervals=2.5, max_timeout_s=3.0)
    for k in range(20):
        fix(inputs, 4.0 * k)  # 0.25 Hz: 2.5 intervals would be 10 s
    assert inputs.timeouts["nav"] == 3.0
    inputs = make(cfg, timeout_intervals=2.5, max_timeout_s=3.0)
    times = [float(k) for k in range(20) if k not in (5, 11)]  # two single losses
    for t in times:
        fix(inputs, t)
    assert inputs.timeouts["nav"] == pytest.approx(2.5)  # the median, not the gaps


def test_off_it_is_the_configured_timeout(cfg: Config) -> None:
    inputs = make(cfg, timeout_intervals=0.0, max_timeout_s=0.0)
    for k in range(20):
        fix(inputs, float(k))
    assert inputs.timeouts["nav"] == 1.0
    assert inputs.stale("nav", 19.0 + 1.01)
    # The alive counters' resync follows the configured timeout, paced or not.
    paced = make(cfg, timeout_intervals=2.5, max_timeout_s=3.0)
    for k in range(20):
        fix(paced, float(k))
    assert paced.resync() == inputs.resync()


@pytest.mark.parametrize(
    ("intervals", "cap", "key", "value"),
    [(1.2, 3.0, "timeout_intervals", 1.2), (2.5, 0.5, "max_timeout_s", 0.5)],
)
def test_bad_pacing_is_refused_naming_the_value(
    intervals: float, cap: float, key: str, value: float
) -> None:
    stream = InputStream(
        bus="nav", period_s=0.2, timeout_s=1.0, timeout_intervals=intervals, max_timeout_s=cap
    )
    with pytest.raises(Invalid) as err:
        stream.check()
    assert err.value.key == key
    assert err.value.value == value
