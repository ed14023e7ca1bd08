"""Shared fixtures: every test fails if it leaves a CAN bus open."""

from __future__ import annotations

import itertools
import weakref
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import pytest

REPO = Path(__file__).resolve().parents[1]
HWCONFIG = REPO / "hwconfig" / "orion7p.yaml"

_open_buses: weakref.WeakSet[can.BusABC] = weakref.WeakSet()
_original_init = can.BusABC.__init__


def _tracking_init(self: can.BusABC, *args: Any, **kwargs: Any) -> None:
    _original_init(self, *args, **kwargs)
    _open_buses.add(self)


can.BusABC.__init__ = _tracking_init  # type: ignore[method-assign]


@pytest.fixture(autouse=True)
def _no_bus_left_open() -> Iterator[None]:
    yield
    leaked = [b for b in list(_open_buses) if not getattr(b, "_is_shutdown", True)]
    for bus in leaked:
        bus.shutdown()
    if leaked:
        pytest.fail(f"test left {len(leaked)} CAN bus(es) open: {[b.channel_info for b in leaked]}")


_channel_ids = itertools.count()


@pytest.fixture
def channel_prefix() -> str:
    """A virtual-bus channel prefix no other test uses (virtual channels are process-global)."""
    return f"t{next(_channel_ids)}"


@pytest.hookimpl(tryfirst=True)
def pytest_pyfunc_call(pyfuncitem: pytest.Function) -> bool | None:
    """Run ``async def`` tests on a fresh event loop (no plugin needed for that)."""
    import asyncio
    import inspect

    if not inspect.iscoroutinefunction(pyfuncitem.obj):
        return None
    names = pyfuncitem._fixtureinfo.argnames
    kwargs = {name: pyfuncitem.funcargs[name] for name in names}
    asyncio.run(asyncio.wait_for(pyfuncitem.obj(**kwargs), timeout=120))
    return True


@pytest.fixture(autouse=True)
def _logging_config_restored() -> Iterator[None]:
    """A test that configures logging in-process (e.g. the recorder at level warning) must
    not filter the events a later test captures: structlog's configuration is global."""
    import structlog

    saved = structlog.get_config()
    yield
    structlog.configure(**saved)
