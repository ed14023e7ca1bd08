"""The edge reads a burst of frames in one wake-up of the loop, and no more than RX_BATCH.

On a bus with a descriptor (SocketCAN) python-can's Notifier reads one frame per
call of its ``loop.add_reader`` callback, so every frame costs a turn of the
event loop; the frames of one master or feedback cycle come back to back. The
edge's Notifier reads what is there, up to ``RX_BATCH`` frames, so a flood still
leaves the loop to its timers between batches; a receive error is a bus state
(the listeners' ``on_error``), never an exception in the loop.
"""

from __future__ import annotations

from collections.abc import Iterator

import can
import pytest

from orion_daemon.can.edge import RX_BATCH, _GuardedNotifier


class _Listener(can.Listener):
    def __init__(self) -> None:
        self.frames: list[can.Message] = []
        self.errors: list[Exception] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append(msg)

    def on_error(self, exc: Exception) -> None:
        self.errors.append(exc)


@pytest.fixture
def pair() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    channel = f"batch-{id(object())}"
    tx = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    rx = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    yield tx, rx
    tx.shutdown()
    rx.shutdown()


def _notifier(listener: _Listener) -> _GuardedNotifier:
    # No buses: no receive thread; the test calls the descriptor path itself.
    return _GuardedNotifier([], [listener])


def test_a_burst_is_read_in_one_wake_up(pair: tuple[can.BusABC, can.BusABC]) -> None:
    tx, rx = pair
    listener = _Listener()
    notifier = _notifier(listener)
    for i in range(3):
        tx.send(can.Message(arbitration_id=0x110 + i, data=bytes(8), is_extended_id=False))
    notifier._on_message_available(rx)
    assert [m.arbitration_id for m in listener.frames] == [0x110, 0x111, 0x112]
    notifier._on_message_available(rx)  # nothing left: returns without a frame
    assert len(listener.frames) == 3
    notifier.stop()


def test_a_flood_is_read_at_most_rx_batch_frames_at_a_time(
    pair: tuple[can.BusABC, can.BusABC],
) -> None:
    tx, rx = pair
    listener = _Listener()
    notifier = _notifier(listener)
    total = 2 * RX_BATCH + 3
    for i in range(total):
        tx.send(can.Message(arbitration_id=0x200, data=bytes([i]), is_extended_id=False))
    counts = []
    while len(listener.frames) < total:
        notifier._on_message_available(rx)
        counts.append(len(listener.frames))
    assert counts == [RX_BATCH, 2 * RX_BATCH, total]
    assert [m.data[0] for m in listener.frames] == list(range(total))  # in order, none lost
    notifier.stop()


def test_a_receive_error_goes_to_the_listeners(pair: tuple[can.BusABC, can.BusABC]) -> None:
    tx, rx = pair
    listener = _Listener()
    notifier = _notifier(listener)
    tx.send(can.Message(arbitration_id=0x120, data=bytes(8), is_extended_id=False))
    calls = [0]
    real_recv = rx.recv

    def failing_recv(timeout: float | None = None) -> can.Message | None:
        calls[0] += 1
        if calls[0] == 2:
            raise can.CanOperationError("Failed to receive: Network is down", 100)
        return real_recv(timeout)

    rx.recv = failing_recv  # type: ignore[method-assign]
    notifier._on_message_available(rx)
    assert len(listener.frames) == 1
    assert len(listener.errors) == 1
    assert "Network is down" in str(listener.errors[0])
    notifier.stop()
