"""The lifecycle of a set of python-can buses: open, receive, drain, close.

:class:`~orion_daemon.can.edge.CanEdge` (decodes and sends) and
:class:`~orion_daemon.can.logfile.BusTap` (records raw frames) differ in what
they do with a frame, not in how their buses live. :class:`BusSet` is that
shared part, so a fix to opening, reception or shutdown reaches both:

* :meth:`BusSet.open` opens every configured bus, or none (a failure closes
  those already opened and raises :class:`~orion_daemon.core.errors.BusError`);
* :meth:`BusSet.start` receives through one ``can.Notifier`` per bus on the
  asyncio loop (SocketCAN: the descriptor is watched with ``loop.add_reader``;
  descriptor-less buses take the Notifier's thread path);
* :meth:`BusSet.pump` drains every bus synchronously instead (virtual time,
  where no thread may deliver);
* :meth:`BusSet.close` stops reception and shuts every bus down, logging and
  going on past any failure, so one broken bus never leaves the others open.

A subclass says what a frame and a receive error mean by overriding
:meth:`BusSet._on_frame` and :meth:`BusSet._on_receive_error`.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Mapping
from typing import Any

import can

from orion_daemon.config.model import BusConfig
from orion_daemon.core.errors import BusError


def open_buses(configs: Mapping[str, BusConfig]) -> dict[str, can.BusABC]:
    """Open one python-can bus per config; on any failure close those opened, raise BusError."""
    buses: dict[str, can.BusABC] = {}
    for name, bc in configs.items():
        try:
            buses[name] = can.Bus(
                interface=bc.interface,
                channel=bc.channel,
                bitrate=bc.bitrate,
                receive_own_messages=False,
            )
        except Exception as exc:  # python-can raises many types for an absent interface
            for bus in buses.values():
                bus.shutdown()
            raise BusError(
                f"bus {name!r}: cannot open {bc.interface} channel {bc.channel!r}: {exc}"
            ) from exc
    return buses


def drain_buses(
    buses: Mapping[str, can.BusABC],
    handle: Callable[[str, can.Message], None],
    on_error: Callable[[str, BaseException], None],
) -> int:
    """Hand every frame waiting on ``buses`` to ``handle`` without blocking; count them.

    A bus whose receive fails is reported to ``on_error`` and left for the next call.
    """
    n = 0
    for name, bus in buses.items():
        while True:
            try:
                msg = bus.recv(0)
            except Exception as exc:  # a receive error must not stop the other buses
                on_error(name, exc)
                break
            if msg is None:
                break
            handle(name, msg)
            n += 1
    return n


class _BusListener(can.Listener):
    """Routes one bus's Notifier callbacks to its :class:`BusSet`, naming the bus."""

    def __init__(self, owner: BusSet, bus: str) -> None:
        self._owner = owner
        self._bus = bus

    def on_message_received(self, msg: can.Message) -> None:
        self._owner._on_frame(self._bus, msg)

    def on_error(self, exc: Exception) -> None:
        self._owner._on_receive_error(self._bus, exc)


class BusSet:
    """Named python-can buses opened, received from and closed together.

    ``log_prefix`` names the warnings a failing close logs
    (``<prefix>_notifier_stop_failed``, ``<prefix>_bus_shutdown_failed``), so each
    user keeps its own event names. A subclass may set ``_notifier_type`` to a
    ``can.Notifier`` subclass.
    """

    _notifier_type: type[can.Notifier] = can.Notifier

    def __init__(self, buses: Mapping[str, BusConfig], *, log: Any, log_prefix: str) -> None:
        self._cfg = dict(buses)
        self._log = log
        self._log_prefix = log_prefix
        self._buses: dict[str, can.BusABC] = {}
        self._notifiers: dict[str, can.Notifier] = {}
        self._loop: asyncio.AbstractEventLoop | None = None

    # ------------------------------------------------------------ what a frame means
    def _on_frame(self, bus: str, msg: can.Message) -> None:
        """One frame received on ``bus``; must not raise."""
        raise NotImplementedError

    def _on_receive_error(self, bus: str, exc: BaseException) -> None:
        """A receive on ``bus`` failed; must not raise."""
        raise NotImplementedError

    # ------------------------------------------------------------ lifecycle
    def open(self) -> None:
        """Open every configured bus; any failure closes what was opened and raises BusError."""
        self._buses = open_buses(self._cfg)

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        """Start receiving through a Notifier per bus on ``loop``."""
        self._loop = loop
        for name in self._buses:
            self._start_notifier(name)

    def _start_notifier(self, name: str) -> None:
        assert self._loop is not None
        self._notifiers[name] = self._notifier_type(
            self._buses[name], [_BusListener(self, name)], timeout=0.1, loop=self._loop
        )

    def pump(self) -> int:
        """Drain every bus synchronously (virtual time); returns frames handled."""
        return drain_buses(self._buses, self._on_frame, self._on_receive_error)

    def stop_receivers(self) -> None:
        """Stop the Notifiers; the buses stay open, so :meth:`pump` can drain them."""
        for notifier in self._notifiers.values():
            try:
                notifier.stop(timeout=1.0)
            except Exception as exc:  # closing must go on for the other buses
                self._log.warning(f"{self._log_prefix}_notifier_stop_failed", error=str(exc))
        self._notifiers.clear()

    def close(self) -> None:
        """Stop reception and shut every bus down; safe to call twice."""
        self.stop_receivers()
        for name, bus in self._buses.items():
            try:
                bus.shutdown()
            except Exception as exc:
                self._log.warning(
                    f"{self._log_prefix}_bus_shutdown_failed", bus=name, error=str(exc)
                )
        self._buses.clear()

    @property
    def bus_configs(self) -> Mapping[str, BusConfig]:
        return self._cfg

    @property
    def is_open(self) -> bool:
        return bool(self._buses)
