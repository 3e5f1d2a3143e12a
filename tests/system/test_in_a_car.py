"""The agent in a car: ``platoon-agent`` on a CAN bus that is not the simulator's, with a car's
configuration and nothing of a simulator anywhere.

The bus is python-can's ``socketcand`` interface on a loopback socketcand server
(``tests.system.canhub``); the test is the car: a node on that bus that sends only what a car's
bus carries (wheel speed, accelerometer, GNSS at 100 Hz; an ESR track at 20 Hz) from a point
mass driven by the agent's own throttle and brake commands, and a car ahead at a steady speed.
A third node is a rogue that sends the simulator's stop frame. V2V is a real Zenoh peer on
loopback, where the test can be the predecessor's radio (signed BSMs) or leave it silent.

Figures (printed, for the closing note): the time from the first sensor frame to the first
command, the commands per second, what the rogue frame did, and how long the controlled stop
took after the radar fell silent.
"""

from __future__ import annotations

import itertools
import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
import pytest
import zenoh

from platoon.agent import can_io
from platoon.agent.core import AgentConfig
from platoon.agent.plausibility import FAULT_CODES
from platoon.agent.protocol import READY_TICK, REPORT_DECODER, AgentRunConfig
from platoon.config import to_toml
from platoon.v2v.link import bsm_key, member_key
from platoon.v2v.neighbours import BsmSender
from platoon.v2v.pki import make_platoon_pki, write_pki
from platoon.v2v.security import Signer
from platoon.v2v.zenoh_io import ZenohOptions, free_tcp_port, open_session
from tests.system.canhub import CanHub

pytestmark = pytest.mark.realtime  # the car and the agent both run on the wall clock

PKI = make_platoon_pki("p1", [1, 2])
CODEC = can_io.Codec()
V0_MPS = 20.0  # both cars
GAP0_M = 20.0  # wider than the 0.6 s policy's 14 m: the follower closes up
LENGTH_M = 4.87


@dataclass
class Car:
    """The car on the bus (the test's node): a point mass that takes the agent's commands (a
    brake request as its deceleration, the throttle as up to 1.5 m/s^2), and the car ahead at
    V0_MPS. ``radar`` off: the ESR falls silent."""

    bus: can.BusABC
    radar: bool = True
    x_m: float = 0.0
    v_mps: float = V0_MPS
    a_mps2: float = 0.0
    x_ahead_m: float = GAP0_M + LENGTH_M
    first_frame_s: float | None = None  # (monotonic) the first sensor frame sent
    radar_off_s: float | None = None
    stopped_s: float | None = None  # when the car came to a standstill
    commands: list[tuple[float, int, float, float]] = field(
        default_factory=list
    )  # t, count, thr, brk
    modes: list[tuple[float, int, int, int]] = field(default_factory=list)  # t, tick, mode, fault
    _cmd: tuple[float, float] = (0.0, 0.0)
    _stop: threading.Event = field(default_factory=threading.Event)

    def run(self) -> None:
        dt = 0.01
        k = 0
        next_t = time.monotonic()
        thr = CODEC.unpacker(can_io.THROTTLE_CMD, "EN", "PCMD", "COUNT")
        brk = CODEC.unpacker(can_io.BRAKE_CMD, "EN", "PCMD", "COUNT")
        hb = CODEC.unpacker(can_io.HEARTBEAT, "TICK", "MODE", "FAULT")
        while not self._stop.is_set():
            while (msg := self.bus.recv(timeout=0.0)) is not None:
                now, data = time.monotonic(), bytes(msg.data)
                if msg.arbitration_id == can_io.THROTTLE_CMD and (v := thr(data)) and v[0]:
                    self._cmd = (v[1], self._cmd[1])
                elif msg.arbitration_id == can_io.BRAKE_CMD and (v := brk(data)) and v[0]:
                    self._cmd = (self._cmd[0], v[1])
                    self.commands.append((now, int(v[2]), *self._cmd))
                elif msg.arbitration_id == can_io.HEARTBEAT and (v := hb(data)):
                    self.modes.append((now, int(v[0]), int(v[1]), int(v[2])))
            throttle, brake = self._cmd
            self.a_mps2 = -brake if brake > 0.0 else 1.5 * throttle
            if self.v_mps <= 0.0 and self.a_mps2 < 0.0:
                self.a_mps2 = 0.0
                if self.stopped_s is None:
                    self.stopped_s = time.monotonic()
            self.v_mps = max(0.0, self.v_mps + self.a_mps2 * dt)
            self.x_m += self.v_mps * dt
            self.x_ahead_m += V0_MPS * dt
            self.send(can_io.STEERING_REPORT, {"SPEED": self.v_mps * can_io.KMH_PER_MPS})
            self.send(can_io.ACCEL, {"ACCEL_X": self.a_mps2})
            self.send(can_io.GNSS, {"POS_X": self.x_m})
            if k % 5 == 0 and self.radar:
                self.send(can_io.RADAR_FIRST, {
                    "TRACK_STATUS": can_io.TRACK_UPDATED, "TRACK_RANGE": self.gap_m,
                    "TRACK_ANGLE": 0.0, "TRACK_RANGE_RATE": V0_MPS - self.v_mps,
                    "TRACK_WIDTH": 2.0, "TRACK_ROLLING_COUNT": (k // 5) & 1,
                })  # fmt: skip
            if self.first_frame_s is None:
                self.first_frame_s = time.monotonic()
            k += 1
            next_t += dt
            time.sleep(max(0.0, next_t - time.monotonic()))

    @property
    def gap_m(self) -> float:
        return self.x_ahead_m - self.x_m - LENGTH_M

    def send(self, fid: int, values: dict[str, float]) -> None:
        self.bus.send(CODEC.frame(fid, values))

    def silence_radar(self) -> None:
        self.radar_off_s = time.monotonic()
        self.radar = False

    def stop(self) -> None:
        self._stop.set()


@dataclass
class Rig:
    hub: CanHub
    certs: Path
    endpoint: str
    session: zenoh.Session
    tmp: Path

    def bus(self) -> can.BusABC:
        return can.Bus(interface="socketcand", channel="can0", host="127.0.0.1", port=self.hub.port)

    def start_agent(self, *extra: str) -> subprocess.Popen[str]:
        """Vehicle 2 with a car's configuration (no lockstep, no formed start, no emulated
        radio) and its predecessor, vehicle 1, on the bus of the test's hub."""
        path = self.tmp / "car.toml"
        cfg = AgentConfig(vehicle_id=2, predecessor=1)
        path.write_bytes(to_toml(AgentRunConfig(agent=cfg)))
        argv = [
            sys.executable, "-m", "platoon.agent.main", "--id", "2", "--certs", str(self.certs),
            "--config", str(path), "--zenoh-connect", self.endpoint,
            "--can", "socketcand:can0", "--bus-kwargs", "host=127.0.0.1", f"port={self.hub.port}",
            "--predecessor-timeout", "1", "--report", str(self.tmp / "report.json"), *extra,
        ]  # fmt: skip
        return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    certs = tmp_path / "certs"
    write_pki(certs, PKI)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    with CanHub() as hub, open_session(ZenohOptions(listen=[endpoint])) as session:
        yield Rig(hub, certs, endpoint, session, tmp_path)


def drive(rig: Rig) -> tuple[Car, threading.Thread, subprocess.Popen[str]]:
    """The agent started and READY (its heartbeat on the bus, before any sensor frame), then
    the car's sensors on."""
    agent = rig.start_agent()
    car = Car(rig.bus())
    deadline = time.monotonic() + 30.0
    ready = False
    while not ready and time.monotonic() < deadline and agent.poll() is None:
        msg = car.bus.recv(timeout=0.2)
        ready = msg is not None and msg.arbitration_id == can_io.HEARTBEAT
    assert ready, "the agent never said READY on the bus"
    t = threading.Thread(target=car.run, daemon=True)
    t.start()
    return car, t, agent


def finish(agent: subprocess.Popen[str], car: Car, t: threading.Thread) -> tuple[int, str]:
    agent.send_signal(signal.SIGTERM)
    try:
        _, err = agent.communicate(timeout=20)
    finally:
        if agent.poll() is None:
            agent.kill()
            agent.communicate()
        car.stop()
        t.join(5)
        car.bus.shutdown()
    return agent.returncode, err


def publish_bsms(rig: Rig, car: Car, stop: threading.Event) -> None:
    """Vehicle 1's radio: its signed BSMs at 10 Hz, where the car ahead is."""
    sender = BsmSender(Signer(PKI.vehicles[1]), 1, "p1", 1, LENGTH_M, 1.85)
    token = rig.session.liveliness().declare_token(member_key("p1", 1))
    pub = rig.session.declare_publisher(bsm_key("p1", 1))
    try:
        while not stop.is_set():
            bsm = sender.compose(
                round(time.time() * 1e6), car.x_ahead_m, V0_MPS, 0.0, 0.0, "cacc", False
            )
            pub.put(sender.sign(bsm))
            time.sleep(0.1)
    finally:
        pub.undeclare()  # type: ignore[no-untyped-call]
        token.undeclare()  # type: ignore[no-untyped-call]


def test_a_follower_drives_in_a_car_without_a_simulator(rig: Rig) -> None:
    """Commands within a second of the first sensor frame, 50 a second with a counting COUNT;
    ACC while the predecessor has no radio (past --predecessor-timeout: it does not give up),
    CACC once its verified BSMs come; a rogue node's stop frame changes nothing."""
    car, t, agent = drive(rig)
    time.sleep(3.0)  # no radio: ACC on the radar alone, for three predecessor-timeouts
    assert agent.poll() is None, agent.communicate()
    acc_modes = {m for _, tick, m, _ in car.modes if tick < READY_TICK - 1}
    stop_bsm = threading.Event()
    radio = threading.Thread(target=publish_bsms, args=(rig, car, stop_bsm), daemon=True)
    radio.start()
    t_radio = time.monotonic()
    time.sleep(2.0)  # the predecessor's radio: CACC once its BSMs agree with the radar
    n_before = len(car.commands)
    rogue = rig.bus()
    time.sleep(0.3)  # (the hub hands a new node frames once it has settled)
    rogue.send(CODEC.frame(can_io.SIM_CLOCK, {"TICK": READY_TICK, "TIME_MS": 0}))
    t_rogue = time.monotonic()
    time.sleep(1.5)
    rogue.shutdown()
    stop_bsm.set()
    radio.join(5)
    alive_after_rogue = agent.poll() is None
    code, err = finish(agent, car, t)
    report = REPORT_DECODER.decode((rig.tmp / "report.json").read_bytes())

    assert car.first_frame_s is not None and car.commands, err
    t_first = car.commands[0][0] - car.first_frame_s
    window = [c for c in car.commands if car.commands[0][0] + 1.0 <= c[0] <= t_rogue]
    rate = (len(window) - 1) / (window[-1][0] - window[0][0])
    counts = [c[1] for c in car.commands]
    steps = {(b - a) % 256 for a, b in itertools.pairwise(counts)}
    after = [c for c in car.commands if c[0] > t_rogue]
    cacc = [tm for tm, tick, m, _ in car.modes if m == can_io.MODE_CODES["cacc"]]
    print(json.dumps({
        "first_command_after_first_sensor_frame_s": round(t_first, 3),
        "commands_per_s": round(rate, 1), "count_steps": sorted(steps),
        "modes_without_radio": sorted(can_io.MODE_NAMES[m] for m in acc_modes),
        "cacc_after_first_bsm_s": None if not cacc else round(cacc[0] - t_radio, 2),
        "commands_in_1_5_s_after_rogue_stop_frame": len(after),
        "inputs_rejected": report.inputs_rejected, "exit": code,
    }))  # fmt: skip
    assert t_first < 1.0
    assert 45.0 <= rate <= 55.0  # the Dataspeed period, 50 Hz
    assert steps == {1}  # every command counts on (the kit's watchdog sees a live agent)
    # No radio: the radar alone (ACC, or dCACC on the tracker's estimate), and no exit.
    assert acc_modes and acc_modes <= {can_io.MODE_CODES["acc"], can_io.MODE_CODES["dcacc"]}
    assert cacc, "CACC never engaged on the predecessor's verified BSMs"
    assert n_before > 0 and alive_after_rogue and len(after) >= 60  # the rogue changed nothing
    assert report.inputs_rejected["sim_clock"] == 1
    assert code == 128 + signal.SIGTERM and "stopped by SIGTERM at t = " in err


def test_a_silent_radar_brings_a_controlled_stop(rig: Rig) -> None:
    """The radar falls silent: within its timeout the agent latches the fault, says so in its
    heartbeat and brakes the car to a standstill at the safe-stop deceleration (no throttle)."""
    car, t, agent = drive(rig)
    time.sleep(2.0)
    car.silence_radar()
    assert car.radar_off_s is not None
    deadline = time.monotonic() + 15.0
    while car.stopped_s is None and time.monotonic() < deadline:
        time.sleep(0.1)
    time.sleep(0.5)
    code, _ = finish(agent, car, t)
    fault = FAULT_CODES["radar-silent"]
    faulted = [tm for tm, _, m, f in car.modes if f == fault]
    braking = [c for c in car.commands if c[0] > car.radar_off_s and c[3] >= 3.0 and c[2] == 0.0]
    assert faulted and braking and car.stopped_s is not None
    detect = faulted[0] - car.radar_off_s
    print(json.dumps({
        "fault_after_radar_silent_s": round(detect, 3),
        "safe_stop_brake_after_radar_silent_s": round(braking[0][0] - car.radar_off_s, 3),
        "standstill_after_radar_silent_s": round(car.stopped_s - car.radar_off_s, 2),
        "exit": code,
    }))  # fmt: skip
    assert 0.1 <= detect <= 0.45  # AgentConfig.radar_timeout_s (0.15 s) and a cycle or two
    safe_stop = can_io.MODE_CODES["safe-stop"]
    assert all(m == safe_stop for tm, tick, m, _ in car.modes if tm > faulted[0] + 0.05)
    assert code == 128 + signal.SIGTERM
