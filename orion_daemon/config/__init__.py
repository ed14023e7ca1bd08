"""The configuration as frozen, validated values: schema, model, every ``*Params``, overrides.

Imports only :mod:`orion_daemon.core`, the standard library and yaml, so a
configuration loads without the numerical stack.
"""
