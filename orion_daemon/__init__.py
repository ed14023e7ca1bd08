"""orion-daemon: keeps an Orion 7P tool tip still in the world while its ROV moves."""

__version__ = "0.1.0"
