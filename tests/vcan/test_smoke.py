"""The real SocketCAN path: python-can and can-utils on vcan links of a real kernel."""

from __future__ import annotations

import asyncio
import errno
import signal
import socket
import struct
import sys
import textwrap
import threading
import time
from pathlib import Path

import can
import pytest

from .conftest import (
    CANDUMP_LINE,
    CANFD_BRS,
    SYNC_ID,
    BusFactory,
    CandumpFactory,
    SpawnFactory,
    cangen,
    cansend,
    recv_until,
)

pytest_plugins = ("pytester",)


def test_python_can_receives_frames_sent_by_cansend(
    can_utils: tuple[str, str], open_bus: BusFactory
) -> None:
    channel = can_utils[0]
    bus = open_bus(channel)

    cansend(channel, "123#DEADBEEF")
    cansend(channel, "1ABCDE01#00FF")

    standard = recv_until(bus, lambda m: m.arbitration_id == 0x123)
    extended = recv_until(bus, lambda m: m.arbitration_id == 0x1ABCDE01)
    assert standard.data == bytes.fromhex("DEADBEEF")
    assert standard.dlc == 4
    assert not standard.is_extended_id
    assert standard.channel == channel
    assert extended.is_extended_id
    assert extended.data == b"\x00\xff"


def test_candump_records_frame_sent_by_python_can(
    can_utils: tuple[str, str], open_bus: BusFactory, candump: CandumpFactory
) -> None:
    channel = can_utils[0]
    recorder = candump(channel)
    bus = open_bus(channel)

    before = time.time()
    bus.send(can.Message(arbitration_id=0x2A5, data=b"\x01\x02\x03", is_extended_id=False))
    recorder.wait_for(lambda m: m.arbitration_id == 0x2A5)
    messages = recorder.stop()

    assert len(messages) == 1, recorder.lines
    (line,) = recorder.lines
    fields = CANDUMP_LINE.match(line)
    assert fields is not None, line
    assert fields["channel"] == channel
    assert fields["frame"] == "2A5#010203"
    (message,) = messages
    assert message.arbitration_id == 0x2A5
    assert message.data == b"\x01\x02\x03"
    assert message.channel == channel
    assert not message.is_extended_id
    assert before - 1.0 <= message.timestamp <= time.time() + 1.0
    assert recorder.returncode == 0, recorder.stderr_text()


def test_links_are_separate(can_utils: tuple[str, str], open_bus: BusFactory) -> None:
    first, second = can_utils
    listener = open_bus(second)

    # Sent first on the other link: if it leaked onto `second` it would arrive first.
    cansend(first, "0AA#01")
    cansend(second, "0BB#02")

    message = listener.recv(timeout=10.0)
    assert message is not None
    assert message.arbitration_id == 0x0BB
    assert message.channel == second


def test_notifier_reads_the_socket_through_the_running_loop(
    vcan_channels: tuple[str, str], open_bus: BusFactory
) -> None:
    channel = vcan_channels[0]
    bus = open_bus(channel)
    sender = open_bus(channel)
    descriptor = bus.fileno()
    assert descriptor >= 0

    async def scenario() -> tuple[can.Message, int, bool, set[str]]:
        loop = asyncio.get_running_loop()
        reader = can.AsyncBufferedReader()
        threads_before = {thread.name for thread in threading.enumerate()}
        notifier = can.Notifier(bus, [reader], loop=loop)
        try:
            new_threads = {thread.name for thread in threading.enumerate()} - threads_before
            sender.send(can.Message(arbitration_id=0x321, data=b"\xca\xfe"))
            message = await asyncio.wait_for(reader.get_message(), timeout=10.0)
            handled_on = threading.get_ident()
            # True only if the loop itself was watching the bus's descriptor.
            watched = loop.remove_reader(descriptor)
        finally:
            notifier.stop()
        return message, handled_on, watched, new_threads

    main_thread = threading.get_ident()
    message, handled_on, watched, new_threads = asyncio.run(scenario())

    assert message.arbitration_id == 0x321
    assert message.data == b"\xca\xfe"
    assert watched
    assert new_threads == set()
    assert handled_on == main_thread


def test_kernel_timestamps_are_set_on_arrival_and_monotonic(
    can_utils: tuple[str, str], open_bus: BusFactory
) -> None:
    channel = can_utils[0]
    count = 20
    bus = open_bus(channel, can_filters=[{"can_id": 0x321, "can_mask": 0x7FF}])

    sent_from = time.time()
    cangen(channel, count, gap_ms=1, options=["-I", "321", "-L", "8", "-D", "i"])
    # Every frame is queued on the socket by now: timestamps taken at read time would be later.
    queued_by = time.time()
    received = [bus.recv(timeout=10.0) for _ in range(count)]

    messages = [message for message in received if message is not None]
    assert len(messages) == count
    stamps = [message.timestamp for message in messages]
    assert all(sent_from <= stamp <= queued_by for stamp in stamps), (sent_from, stamps, queued_by)
    assert stamps == sorted(stamps)
    assert len(set(stamps)) == count
    # cangen's incrementing payload: the kernel kept the sending order.
    first_bytes = [message.data[0] for message in messages]
    assert first_bytes == [(first_bytes[0] + index) % 256 for index in range(count)]


def test_error_frames_reach_only_buses_that_want_them(
    can_utils: tuple[str, str], open_bus: BusFactory
) -> None:
    channel = can_utils[0]
    wants_errors = open_bus(channel)
    ignores_errors = open_bus(channel, ignore_rx_error_frames=True)

    # CAN_ERR_FLAG | CAN_ERR_CRTL, data[1] = CAN_ERR_CRTL_RX_WARNING; then a plain frame.
    cansend(channel, "20000004#0004000000000000")
    cansend(channel, "456#01")

    error = recv_until(wants_errors, lambda m: m.is_error_frame)
    assert error.arbitration_id == 0x4
    assert error.data[1] == 0x04
    first_seen = ignores_errors.recv(timeout=10.0)
    assert first_seen is not None
    assert not first_seen.is_error_frame
    assert first_seen.arbitration_id == 0x456


def test_oversized_classic_frames_are_refused(
    can_utils: tuple[str, str], open_bus: BusFactory
) -> None:
    channel = can_utils[0]
    classic = open_bus(channel)

    # struct can_frame with can_dlc = 9: the kernel itself must refuse it.
    nine_byte_dlc = struct.pack("=IB3x8s", 0x123, 9, bytes(8))
    with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as raw:
        raw.bind((channel,))
        with pytest.raises(OSError, match="Invalid argument") as refused:
            raw.send(nine_byte_dlc)
    assert refused.value.errno == errno.EINVAL

    with pytest.raises(ValueError, match="<= 8 for normal CAN"):
        can.Message(arbitration_id=0x123, data=bytes(9), check=True)

    fd_frame = can.Message(arbitration_id=0x123, data=bytes(range(64)), is_fd=True)
    with pytest.raises(can.CanError):
        classic.send(fd_frame)


def test_fd_frames_round_trip_on_an_fd_socket(
    can_utils: tuple[str, str], open_bus: BusFactory, candump: CandumpFactory
) -> None:
    channel = can_utils[0]
    recorder = candump(channel)
    fd_bus = open_bus(channel, fd=True)
    payload = bytes(range(64))

    fd_bus.send(
        can.Message(
            arbitration_id=0x124,
            data=payload,
            is_fd=True,
            bitrate_switch=True,
            is_extended_id=False,
        )
    )
    recorded = recorder.wait_for(lambda m: m.arbitration_id == 0x124)

    assert recorded.is_fd
    assert recorded.bitrate_switch
    assert not recorded.is_extended_id
    assert recorded.data == payload
    (line,) = recorder.lines
    fields = CANDUMP_LINE.match(line)
    assert fields is not None, line
    can_id, flags_and_data = fields["frame"].split("##")
    assert can_id == "124"
    assert int(flags_and_data[0], 16) & CANFD_BRS


def test_spawned_process_sees_frames_from_the_test(
    can_utils: tuple[str, str], spawn: SpawnFactory
) -> None:
    channel = can_utils[0]
    listener = textwrap.dedent(
        f"""
        import can
        with can.Bus(interface="socketcan", channel={channel!r}) as bus:
            print("listening", flush=True)
            message = bus.recv(timeout=30)
            print("got", hex(message.arbitration_id), message.data.hex(), flush=True)
        """
    )
    child = spawn(sys.executable, "-c", listener, lifetime=60)
    child.wait_for_output("listening", timeout=30)

    cansend(channel, "07B#BEEF")
    result = child.wait(timeout=30)

    assert result.returncode == 0, result.stderr
    assert "got 0x7b beef" in result.stdout
    assert not result.expired


def test_spawned_process_is_ended_at_its_lifetime(spawn: SpawnFactory) -> None:
    child = spawn(sys.executable, "-c", "import time; time.sleep(600)", lifetime=0.5)

    result = child.wait(timeout=30)

    assert result.expired
    assert result.returncode == -signal.SIGTERM


def test_recorder_hides_its_sync_frames(
    can_utils: tuple[str, str], candump: CandumpFactory
) -> None:
    first, second = can_utils
    recorder = candump(first, second)

    cansend(second, "5A5#AA")
    recorder.wait_for(lambda m: m.arbitration_id == 0x5A5)
    messages = recorder.stop()

    assert [message.arbitration_id for message in messages] == [0x5A5]
    assert messages[0].channel == second
    assert all(f"{SYNC_ID:08X}#" not in line for line in recorder.lines)


def test_a_bus_left_open_fails_the_test(
    vcan_channels: tuple[str, str], pytester: pytest.Pytester
) -> None:
    pytester.makeconftest(Path(__file__).with_name("conftest.py").read_text())
    pytester.makepyfile(
        test_leak=f"""
        import can

        def test_forgets_to_close(vcan_channels):
            can.Bus(interface="socketcan", channel={vcan_channels[0]!r})

        def test_closes(vcan_channels):
            with can.Bus(interface="socketcan", channel={vcan_channels[0]!r}):
                pass
        """
    )

    # Without hypothesis's plugin: importing it costs ~20 s in a TCG guest.
    result = pytester.runpytest_inprocess(
        "-m", "vcan", "-p", "no:cacheprovider", "-p", "no:hypothesispytest"
    )

    result.assert_outcomes(passed=2, errors=1)
    result.stdout.fnmatch_lines(["*test left 1 bus(es) open: *vcan0*"])
