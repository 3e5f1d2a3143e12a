"""The agent's logic, free of I/O: perception, the longitudinal stack, command and BSM timing.

Both the agent process (``platoon.agent.main``, which feeds it from a CAN bus and a Zenoh link)
and the in-process simulator (which feeds it the same quantised numbers directly) run this
object; there is no simulator-only copy.

Per control cycle (100 Hz): take the sensors (speed, acceleration, position; radar tracks when a
scan arrived), pick the in-lane target, run the upper and low-level controllers, and say whether
this cycle sends the drive-by-wire commands (every 2nd cycle: 50 Hz, the Dataspeed period) and
a BSM (every 1/bsm_hz).

Perception here is ideal-from-radar (the radar/camera issue replaces it): the nearest track
whose lateral offset is inside half a lane width on a straight road (the paper's fallback when no
lane line is visible), its range as the gap (the radar sits at the front bumper) and its range
rate; between 20 Hz scans the gap is extrapolated with the range rate.
"""

from __future__ import annotations

from dataclasses import dataclass

import msgspec
from cryptography import x509

from platoon.agent.longitudinal import ControlParams, LongitudinalController
from platoon.agent.perception import LANE_HALF_WIDTH_M, RadarTrack, select_in_lane_target
from platoon.config import V2VParams
from platoon.v2v.messages import Bsm, ControlMode
from platoon.v2v.neighbours import BsmSender, ChannelParams, NeighbourTable
from platoon.v2v.pki import Identity
from platoon.v2v.security import Signer, Verifier


class AgentConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    vehicle_id: int
    platoon: str = "p1"
    predecessor: int | None = None  # None: this vehicle leads (follows the scenario's target)
    control: ControlParams = ControlParams()
    bsm_hz: float = 10.0
    stale_after_s: float = 0.5
    command_period_cycles: int = 2  # 50 Hz at 100 Hz control
    lane_half_width_m: float = LANE_HALF_WIDTH_M
    length_m: float = 4.87
    width_m: float = 1.85


@dataclass(slots=True)
class CycleOutput:
    throttle: float
    brake_mps2: float
    send_command: bool
    bsm: Bsm | None  # this cycle's BSM, to be signed (``AgentCore.sign``) and sent
    mode: ControlMode | str
    a_des_mps2: float
    gap_m: float | None


class AgentCore:
    def __init__(self, cfg: AgentConfig, sender: BsmSender, table: NeighbourTable) -> None:
        self.cfg = cfg
        self.sender = sender
        self.table = table
        self.leader = cfg.predecessor is None
        self.ctl = LongitudinalController(cfg.control)
        self._dt = cfg.control.dt_s
        self._bsm_period = max(1, round(1.0 / (cfg.bsm_hz * self._dt)))
        self._target: RadarTrack | None = None
        self._scan_t = 0.0
        self.mode: str = "leader" if self.leader else self.ctl.upper.mode

    def start_moving(self, v_mps: float, t_s: float) -> None:
        """The platoon starts formed: controller in equilibrium, the predecessor's BSM 'heard'."""
        self.ctl.upper.start_moving(v_mps, 0.0)
        if self.cfg.predecessor is not None:
            self.table.seed_neighbour(self.cfg.predecessor, t_s - self._dt, 0.0)

    def on_radar(self, t_s: float, tracks: list[RadarTrack]) -> None:
        self._target = select_in_lane_target(tracks, self.cfg.lane_half_width_m)
        self._scan_t = t_s

    def step(
        self,
        k: int,
        v_mps: float,
        a_mps2: float,
        x_m: float,
        t_s: float | None = None,
        predecessor_present: bool = True,
    ) -> CycleOutput:
        """Control cycle k at time t_s (default k dt: simulated time). ``predecessor_present``:
        False once the predecessor's liveliness token is gone (its BSMs are then stale at once).
        """
        t = k * self._dt if t_s is None else t_s
        cfg = self.cfg
        if self.leader:
            out = CycleOutput(0.0, 0.0, False, None, "leader", a_mps2, None)
        else:
            self.table.poll(t)
            pred = cfg.predecessor
            assert pred is not None
            a_pred = (
                self.table.fresh_accel(pred, t, cfg.stale_after_s) if predecessor_present else None
            )
            tgt = self._target
            if tgt is None:
                gap, rr = None, 0.0
            else:
                rr = tgt.range_rate_mps
                gap = tgt.range_m + rr * (t - self._scan_t)
            thr, brk = self.ctl.step(v_mps, a_mps2, gap, rr, a_pred)
            up = self.ctl.upper
            mode = "hold" if up.holding else up.mode
            self.mode = up.mode
            send = k % cfg.command_period_cycles == 0
            out = CycleOutput(thr, brk, send, None, mode, up.a_des_mps2, gap)
        if k % self._bsm_period == 0:
            bsm_mode: ControlMode = (
                "leader" if self.leader else ("cacc" if self.ctl.upper.mode == "cacc" else "acc")
            )
            out.bsm = self.sender.compose(
                round(t * 1e6), x_m, v_mps, a_mps2, out.a_des_mps2, bsm_mode, out.brake_mps2 > 0.0
            )
        return out

    def sign(self, bsm: Bsm) -> bytes:
        """A BSM of ``step``'s, signed for the radio (after the cycle's commands are out: the
        signature is the cycle's costliest part and nothing in the loop waits for it)."""
        return self.sender.sign(bsm)

    @property
    def bsm_period_cycles(self) -> int:
        return self._bsm_period

    def safe_stop(self, v_mps: float, a_mps2: float) -> tuple[float, float]:
        return self.ctl.safe_stop(v_mps, a_mps2)


def channel_params(v2: V2VParams) -> ChannelParams:
    """The emulated radio of a receiver, from the run's V2V settings."""
    return ChannelParams(
        latency_s=v2.latency_ms / 1000.0, jitter_s=v2.jitter_ms / 1000.0, loss=v2.loss,
        burst_len=v2.burst_len, bsm_hz=v2.bsm_hz,
        blackouts=tuple((float(a), float(b)) for a, b in v2.blackouts),
    )  # fmt: skip


def build_agent_core(
    cfg: AgentConfig,
    v2: V2VParams,
    identity: Identity,
    ca: x509.Certificate,
    trusted: list[x509.Certificate],
    seed: int,
) -> AgentCore:
    """An agent core with its signer, verifier and neighbour table: the agent process and the
    in-process simulator both build theirs here."""
    sender = BsmSender(
        Signer(identity, signing=v2.sign),
        cfg.vehicle_id,
        cfg.platoon,
        cfg.vehicle_id,
        cfg.length_m,
        cfg.width_m,
        seed,
    )
    verifier = Verifier(ca, cfg.platoon, trusted, check_signatures=v2.sign)
    table = NeighbourTable(verifier, cfg.vehicle_id, channel_params(v2), seed)
    return AgentCore(cfg, sender, table)
