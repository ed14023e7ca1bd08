"""orion-sim's command line."""

from __future__ import annotations

import pytest

from orion_daemon.sim.can_sim import DEFAULT_LOG_RATE_HZ
from orion_daemon.sim.main import build_parser


def test_orion_sim_truth_rate_is_a_positive_rate() -> None:
    parser = build_parser()
    assert parser.parse_args(["--truth-hz", "10"]).truth_hz == 10.0
    assert parser.parse_args([]).truth_hz == DEFAULT_LOG_RATE_HZ
    for bad in ("0", "-5", "fast"):
        with pytest.raises(SystemExit):
            parser.parse_args(["--truth-hz", bad])
