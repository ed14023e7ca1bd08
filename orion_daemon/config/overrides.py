"""Command-line overrides of the configured buses: one ``--channel-map`` syntax everywhere.

Every tool that opens or reads the buses (``orion-daemon``, ``orion-sim``,
``orionctl record``, ``orion-replay``, ``orion-viz --can``) takes ``--channel-map BUS=CHANNEL,...``,
e.g. ``arm=vcan0,nav=vcan1``, parsed here. A bus name the config does not
have, a malformed item, a bus named twice and two buses on one channel are
each refused with one :class:`~orion_daemon.core.errors.ConfigError` naming
the bad item.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

from orion_daemon.config.model import BusConfig, Config
from orion_daemon.core.errors import ConfigError


def parse_channel_map(text: str, buses: Mapping[str, object]) -> dict[str, str]:
    """``"arm=vcan0,nav=vcan1"`` -> ``{"arm": "vcan0", "nav": "vcan1"}``; bus names checked."""
    out: dict[str, str] = {}
    for item in text.split(","):
        name, sep, channel = (s.strip() for s in item.partition("="))
        if not sep or not name or not channel:
            raise ConfigError(
                f"--channel-map: got {item.strip()!r}, expected BUS=CHANNEL with BUS one of "
                + ", ".join(buses)
            )
        if name not in buses:
            raise ConfigError(
                f"--channel-map: got bus {name!r}, expected one of: {', '.join(buses)}"
            )
        if name in out:
            raise ConfigError(f"--channel-map: got bus {name!r} twice, expected each bus once")
        out[name] = channel
    return out


def check_distinct_channels(buses: Mapping[str, BusConfig]) -> None:
    """Two buses on one interface channel would hear each other's frames: refused."""
    seen: dict[tuple[str, str], str] = {}
    for name, bus in buses.items():
        key = (bus.interface, bus.channel)
        if key in seen:
            raise ConfigError(
                f"--channel-map: got buses {seen[key]} and {name} both on "
                f"{bus.interface}:{bus.channel}, expected one channel per bus"
            )
        seen[key] = name


def override_buses(
    cfg: Config, channel_map: str | None, interface: str | None = None
) -> dict[str, BusConfig]:
    """The config's buses with ``--channel-map`` and ``--interface`` applied."""
    channels = parse_channel_map(channel_map, cfg.can.buses) if channel_map else {}
    buses = {
        name: dataclasses.replace(
            bus, interface=interface or bus.interface, channel=channels.get(name, bus.channel)
        )
        for name, bus in cfg.can.buses.items()
    }
    check_distinct_channels(buses)
    return buses


def virtual_buses(cfg: Config, prefix: str = "orion") -> dict[str, BusConfig]:
    """Every configured bus on python-can's in-process virtual bus, channel ``<prefix>-<bus>``."""
    return {
        name: dataclasses.replace(b, interface="virtual", channel=f"{prefix}-{name}")
        for name, b in cfg.can.buses.items()
    }
