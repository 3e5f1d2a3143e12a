"""The simulator's python-can interface over real Zenoh on loopback: frames carry the time they
were sent and the bus's channel; a node on a car's bus (a logger) also receives what the car's
agent sends, the agent's own bus does not, and no bus receives its own frames."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from typing import Any

import can
import pytest

from platoon.agent import can_io
from platoon.sim.backends.can_transport import (
    BATCH_DECODER,
    BATCH_ENCODER,
    SimCanBus,
    broadcast_key,
    can_key,
)
from platoon.v2v.zenoh_io import ZenohOptions, free_tcp_port, open_session


def _recv(bus: can.BusABC, timeout_s: float = 5.0) -> can.Message:
    msg = bus.recv(timeout=timeout_s)
    assert msg is not None
    return msg


@contextlib.contextmanager
def car_three() -> Iterator[tuple[Any, SimCanBus, list[list[Any]], str]]:
    """A world's session listening on a free port, what it hears from car 3's bus (the
    batches, with their runs' times), and car 3's agent's bus (lockstep) connected to it."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    sent: list[list[Any]] = []
    with open_session(ZenohOptions(listen=[endpoint])) as world:
        world.declare_subscriber(
            can_key("p1", 3, "tx"),
            lambda s: sent.append(BATCH_DECODER.decode(s.payload.to_bytes())),
        )
        agent = SimCanBus("p1/3", connect=endpoint, lockstep=True, agent_frames=False)
        try:
            yield world, agent, sent, endpoint
        finally:
            agent.shutdown()


def wait_matched(pub: Any) -> None:
    deadline = time.monotonic() + 20.0
    while not pub.matching_status.matching:
        assert time.monotonic() < deadline
        time.sleep(0.02)


@pytest.mark.realtime
def test_time_stamps_channel_and_who_hears_whom() -> None:
    codec = can_io.Codec()
    with car_three() as (world, agent, sent, endpoint):
        logger = SimCanBus("p1/3", connect=endpoint)
        try:
            pub = world.declare_publisher(broadcast_key("p1"))
            wait_matched(pub)
            time.sleep(0.3)  # the logger's subscription to the agent's frames, too
            speed = codec.encode(can_io.STEERING_REPORT, {"SPEED": 72.0})
            clock = codec.encode(can_io.SIM_CLOCK, {"TICK": 125, "TIME_MS": 1250})
            # Two ticks of car 3 in one message (lockstep rounds do this), nothing for 0-2.
            runs = [(1.25, [(can_io.STEERING_REPORT, speed), (can_io.SIM_CLOCK, clock)]),
                    (1.26, [(can_io.STEERING_REPORT, speed)])]  # fmt: skip
            pub.put(BATCH_ENCODER.encode([[], [], [], runs]))
            for bus in (agent, logger):
                got = [_recv(bus) for _ in range(3)]
                assert [m.timestamp for m in got] == [1.25, 1.25, 1.26]
                assert {m.channel for m in got} == {"p1/3"}
                assert [bytes(m.data) for m in got] == [speed, clock, speed]
            # The agent answers (lockstep): stamped with the time of what it read last.
            heartbeat = codec.frame(can_io.HEARTBEAT, {"TICK": 126})
            agent.send(heartbeat)
            msg = _recv(logger)
            assert (msg.arbitration_id, msg.timestamp, msg.channel) == (
                can_io.HEARTBEAT, 1.26, "p1/3",
            )  # fmt: skip
            # A bus outside lockstep stamps with the wall clock; it does not hear itself, and
            # the agent's bus does not hear it.
            t0 = time.time()
            logger.send(heartbeat)
            deadline = time.monotonic() + 5.0
            while len(sent) < 2:
                assert time.monotonic() < deadline
                time.sleep(0.01)
            assert sent[0] == [(1.26, [(can_io.HEARTBEAT, bytes(heartbeat.data))])]
            ((t_wall, frames),) = sent[1]
            assert t0 <= t_wall <= time.time() and frames == [(can_io.HEARTBEAT, heartbeat.data)]
            assert logger.recv(timeout=0.3) is None and agent.recv(timeout=0.3) is None
        finally:
            logger.shutdown()


@pytest.mark.realtime
def test_a_lockstep_answer_waits_for_a_tick_still_to_read_and_for_nothing_else() -> None:
    """The agent's answer (its heartbeat) is held back while another tick's clock frame waits
    to be read (it answers both at once), but not for frames that are no tick's: a node that
    floods the bus must not hold the answer until the simulator gives the agent up."""
    codec = can_io.Codec()
    with car_three() as (world, agent, sent, _):
        pub = world.declare_publisher(can_key("p1", 3, "rx"))
        wait_matched(pub)
        clocks = [codec.encode(can_io.SIM_CLOCK, {"TICK": k, "TIME_MS": 10 * k}) for k in (1, 2)]
        pub.put(BATCH_ENCODER.encode([(0.01, [(can_io.SIM_CLOCK, clocks[0])]),
                                      (0.02, [(can_io.SIM_CLOCK, clocks[1])])]))  # fmt: skip
        assert bytes(_recv(agent).data) == clocks[0]
        agent.send(codec.frame(can_io.HEARTBEAT, {"TICK": 1}))
        time.sleep(0.3)
        assert sent == []  # tick 2 is still to be read: the two answers go together
        assert bytes(_recv(agent).data) == clocks[1]
        pub.put(BATCH_ENCODER.encode([(0.0, [(can_io.THROTTLE_CMD, bytes(8))])]))
        time.sleep(0.3)  # (in the agent's queue, unread, when it answers)
        agent.send(codec.frame(can_io.HEARTBEAT, {"TICK": 2}))
        deadline = time.monotonic() + 5.0
        while not sent:
            assert time.monotonic() < deadline, "the answer was held back"
            time.sleep(0.01)
        assert [[t for t, _ in runs] for runs in sent] == [[0.01, 0.02]]
