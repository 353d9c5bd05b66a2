"""The robot protocol's messages and the UDP endpoint: round trips, and every malformed or foreign
datagram dropped and counted, never raised."""

import socket
import struct
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from imogic_jax.executor import protocol
from imogic_jax.executor.transport import Endpoint

finite = st.floats(-1e6, 1e6, allow_nan=False)


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**32 - 1), st.lists(finite, min_size=1, max_size=9), st.booleans())
def test_a_state_round_trips_bit_for_bit(sequence, values, with_wrench):
    qpos = np.array(values)
    qvel = -qpos[::-1]
    wrench = np.arange(6.0) if with_wrench else None
    message = protocol.decode(protocol.encode_state(sequence, 11, 22, qpos, qvel, wrench))
    assert message.header == protocol.Header(protocol.Kind.STATE, sequence, 11)
    assert message.robot_time_ns == 22
    np.testing.assert_array_equal(message.qpos, qpos)
    np.testing.assert_array_equal(message.qvel, qvel)
    assert (message.wrench is None) == (not with_wrench)


def test_a_command_round_trips_and_its_layout_is_the_documented_one():
    datagram = protocol.encode_command(7, 123, protocol.Mode.TORQUE, 42, [1.5, -2.0])
    assert datagram[:4] == b"IMJX"
    assert struct.unpack_from("<HHIQI", datagram, 4) == (1, 2, 7, 123, 12 + 16)
    assert struct.unpack_from("<B3xIH2x", datagram, 24) == (1, 42, 2)
    assert struct.unpack_from("<2d", datagram, 36) == (1.5, -2.0)
    message = protocol.decode(datagram)
    assert message.mode == protocol.Mode.TORQUE and message.state_sequence == 42
    np.testing.assert_array_equal(message.torque, [1.5, -2.0])


def test_a_state_may_carry_nan_but_a_command_may_not():
    state = protocol.decode(protocol.encode_state(1, 0, 0, [np.nan], [0.0]))
    assert np.isnan(state.qpos[0])
    with pytest.raises(protocol.ProtocolError, match="not finite"):
        protocol.decode(protocol.encode_command(1, 0, protocol.Mode.TORQUE, 1, [np.inf]))


GOOD = protocol.encode_state(1, 0, 0, [0.1, 0.2], [0.0, 0.0])


@pytest.mark.parametrize(("datagram", "message"), [
    (b"", "truncated"),
    (GOOD[:20], "truncated"),
    (b"XXXX" + GOOD[4:], "bad magic"),
    (GOOD[:4] + struct.pack("<H", 2) + GOOD[6:], "protocol version 2"),
    (GOOD[:6] + struct.pack("<H", 9) + GOOD[8:], "unknown message kind 9"),
    (GOOD[:-8], "announces"),
    (GOOD + b"\0" * 8, "announces"),
    (GOOD[:20] + struct.pack("<I", len(GOOD) - 24 + 8) + GOOD[24:] + b"\0" * 8, "takes"),
    (protocol.encode_command(1, 0, protocol.Mode.HOLD, 1, [0.0])[:24]
     + struct.pack("<B3xIH2x", 7, 1, 1) + b"\0" * 8, "unknown command mode 7"),
])
def test_malformed_datagrams_raise_a_protocol_error_naming_the_problem(datagram, message):
    with pytest.raises(protocol.ProtocolError, match=message):
        protocol.decode(datagram)


def test_the_sequence_tracker_counts_gaps_and_drops_old_messages_across_the_wrap():
    tracker = protocol.SequenceTracker()
    accepted = [tracker.accept(number) for number in (2**32 - 2, 2**32 - 1, 1, 0, 1, 4)]
    assert accepted == [True, True, True, False, False, True]
    assert (tracker.lost, tracker.reordered) == (1 + 2, 2)  # 0 skipped at the wrap; 2 and 3 later


def _wait_for(endpoint, count):
    for _ in range(200):
        if endpoint.counters().received + endpoint.counters().malformed + endpoint.counters().foreign >= count:
            return
        time.sleep(0.005)


def test_the_endpoint_keeps_the_newest_valid_state_and_counts_everything_it_drops():
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sender.bind(("127.0.0.1", 0))
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind(("127.0.0.1", 0))
    endpoint = Endpoint(("127.0.0.1", 0), expect=protocol.Kind.STATE, peer=sender.getsockname())
    try:
        target = endpoint.address
        for datagram in (protocol.encode_state(1, 0, 0, [1.0], [0.0]), b"garbage",
                         protocol.encode_state(3, 0, 0, [3.0], [0.0]), protocol.encode_state(2, 0, 0, [2.0], [0.0]),
                         protocol.encode_command(9, 0, protocol.Mode.STOP, 0, [0.0])):
            sender.sendto(datagram, target)
        stranger.sendto(protocol.encode_state(10, 0, 0, [10.0], [0.0]), target)
        time.sleep(0.05)
        newest = endpoint.drain()
        assert newest is not None and newest.message.qpos[0] == 3.0
        counters = endpoint.counters()
        assert counters == counters._replace(received=2, malformed=2, foreign=1, reordered=1, lost=1)
        assert endpoint.drain() is None
    finally:
        endpoint.close()
        sender.close()
        stranger.close()


def test_an_endpoint_without_a_peer_accepts_nothing_and_sends_nowhere():
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    endpoint = Endpoint(("127.0.0.1", 0), expect=protocol.Kind.STATE)
    try:
        endpoint.send(b"nothing")
        sender.sendto(protocol.encode_state(1, 0, 0, [1.0], [0.0]), endpoint.address)
        time.sleep(0.05)
        assert endpoint.drain() is None and endpoint.counters().foreign == 1
    finally:
        endpoint.close()
        sender.close()
