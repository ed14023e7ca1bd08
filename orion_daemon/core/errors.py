"""One root exception per lifecycle phase, so callers can catch by phase."""


class OrionError(Exception):
    """Root of every error orion-daemon raises on purpose."""


class ConfigError(OrionError):
    """The configuration, DBC or URDF is unusable; raised at start-up only."""


class BusError(OrionError):
    """A CAN bus could not be opened or used."""
