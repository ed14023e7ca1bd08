"""Attributes of the daemon that live in its parts (for its readers' convenience).

The daemon's state is owned by its parts (inputs, command output, bypass, ...);
tests, tools and the control server read a few of those values as attributes of
the daemon itself. :class:`PartAttr` forwards such an attribute to the part that
owns it, so there is one copy of the state and one owner.
"""

from __future__ import annotations

from typing import Generic, TypeVar, overload

T = TypeVar("T")


class PartAttr(Generic[T]):
    """An attribute of the owner that lives in one of its parts: read and written there.

    ``command_q = PartAttr[list[float] | None]("output")`` makes ``daemon.command_q``
    read and assign ``daemon.output.command_q``; a second argument names the
    part's attribute when it differs.
    """

    def __init__(self, part: str, attr: str | None = None) -> None:
        self.part = part
        self.attr = attr or ""

    def __set_name__(self, owner: type, name: str) -> None:
        self.attr = self.attr or name

    @overload
    def __get__(self, obj: None, owner: type | None = None) -> PartAttr[T]: ...
    @overload
    def __get__(self, obj: object, owner: type | None = None) -> T: ...
    def __get__(self, obj: object | None, owner: type | None = None) -> T | PartAttr[T]:
        if obj is None:
            return self
        return getattr(getattr(obj, self.part), self.attr)  # type: ignore[no-any-return]

    def __set__(self, obj: object, value: T) -> None:
        setattr(getattr(obj, self.part), self.attr, value)
