"""The floor of the process backend's lockstep speed: an agent process without control work.

    python benchmarks/floor_agent.py --replay DIR <platoon-agent's options>

``benchmarks/process_sim.py`` runs the lockstep protocol twice in turn, with the real agents and
with this one, and reads the real rate against this floor. It is the real agent process with
one part swapped: ``platoon.agent.main`` runs as it is (the same Zenoh session, the run
configuration fetched and checked, the CAN transport over Zenoh, ``Agent``'s cycle: every frame
decoded, the wait in lockstep for the predecessor's BSM, the commands every 2nd cycle, the
heartbeat every cycle, a BSM composed, signed and published every 10th, the report at the end),
but the ``AgentCore`` it builds is a :class:`FloorCore`, whose ``step`` does no perception,
estimation or control: it replays what the real agent of the same vehicle sent in a real run of
the same configuration (throttle, brake, desired acceleration and mode, read from that run's
trace; ``write_replays``).

Left out, as the control work: the ego-motion filter, the radar target's selection and IMM
tracking (the radar frames are still decoded, then dropped), the BSM's match with the radar
target and its fusion, the upper and low-level controllers. Kept, as the radio's protocol and
not control: every BSM is signed (ECDSA P-256) and verified as the real agent does it (on
arrival, ``Verifier.precheck``, and at delivery through the emulated radio,
``NeighbourTable.poll``), and the predecessor's newest fresh BSM is looked up each cycle. A BSM
carries the raw readings where the real one carries filtered values (the same fields, the same
size). Telemetry is left out by both: nobody subscribes to it in a lockstep run.

Replaying the real run's commands, rather than holding a constant pedal, drives every car as
the real agents did: the world steps the same physics on the same commands, so the floor run
completes the same ticks (no collision where the real run had none), its frames carry the same
values and its trace is the real run's bit for bit (``process_sim.py`` reports whether it is).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import msgspec
from cryptography import x509

from platoon.agent import main as agent_main
from platoon.agent.can_io import MODE_NAMES
from platoon.agent.core import AgentConfig, AgentCore, CycleOutput, build_agent_core
from platoon.agent.perception import RadarTrack
from platoon.config import V2VParams
from platoon.v2v.messages import ControlMode
from platoon.v2v.pki import Identity

if TYPE_CHECKING:  # (the agent process imports nothing of the simulator's)
    from platoon.sim.outputs.result import Trace

HERE = Path(__file__).resolve()


class Replay(msgspec.Struct, frozen=True):
    """What one vehicle's agent sent for each tick of a real run (as the world decoded it)."""

    throttle: list[float]
    brake_mps2: list[float]
    a_des_mps2: list[float]
    mode: list[int]  # platoon.agent.can_io.MODE_CODES


def replay_path(folder: Path, vehicle: int) -> Path:
    return folder / f"veh-{vehicle}.msgpack"


def write_replays(trace: Trace, folder: Path) -> None:
    """One replay file per vehicle, from a real run's trace: the commands a car holds over
    tick k are those its agent sent at tick k (every command tick) or before."""
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(trace.x_m.shape[1]):
        replay = Replay(
            trace.throttle[:, i].tolist(),
            trace.brake_mps2[:, i].tolist(),
            trace.a_des_mps2[:, i].tolist(),
            trace.mode[:, i].tolist(),
        )
        replay_path(folder, i).write_bytes(msgspec.msgpack.encode(replay))


def floor_command(folder: Path) -> list[str]:
    """What starts a floor agent in place of ``platoon-agent`` (``run_process``'s
    ``agent_command``), replaying the files in ``folder``."""
    return [sys.executable, str(HERE), "--replay", str(folder)]


class FloorCore(AgentCore):
    """An ``AgentCore`` whose cycle replays a recorded run instead of computing it; built on
    the real core's BSM sender and neighbour table (its signer and verifier)."""

    def __init__(self, core: AgentCore, replay: Replay) -> None:
        super().__init__(core.cfg, core.sender, core.table)
        self.replay = replay
        self.modes = [MODE_NAMES.get(m, "safe-stop") for m in replay.mode]
        self.last = len(replay.mode) - 1

    def start_moving(self, v_mps: float, t_s: float) -> None:
        pass

    def on_radar(self, t_s: float, tracks: list[RadarTrack]) -> None:
        pass  # decoded by the agent, then dropped: perception is control work

    def step(
        self,
        k: int,
        v_mps: float,
        a_mps2: float,
        x_m: float,
        t_s: float | None = None,
        predecessor_present: bool = True,
    ) -> CycleOutput:
        t = k * self._dt if t_s is None else t_s
        cfg = self.cfg
        r = self.replay
        j = k if k < self.last else self.last
        if self.leader:
            out = CycleOutput(0.0, 0.0, False, None, "leader", a_mps2, None)
            bsm_mode: ControlMode = "leader"
        else:
            table = self.table
            table.poll(t)  # the emulated radio delivers, and verification ends, here
            if predecessor_present and cfg.predecessor is not None:
                table.fresh(cfg.predecessor, t, cfg.stale_after_s)
            mode = self.modes[j]
            send = k % cfg.command_period_cycles == 0
            out = CycleOutput(
                r.throttle[j], r.brake_mps2[j], send, None, mode, r.a_des_mps2[j], None
            )
            bsm_mode = "cacc" if mode == "cacc" else "acc"
        if k % self._bsm_period == 0:
            out.bsm = self.sender.compose(
                round(t * 1e6), x_m, v_mps, a_mps2, out.a_des_mps2, bsm_mode,
                out.brake_mps2 > 0.0,
            )  # fmt: skip
        return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    own = argparse.ArgumentParser(prog="floor_agent", add_help=False)
    own.add_argument("--replay", type=Path, required=True, metavar="DIR")
    args, rest = own.parse_known_args(argv)
    vehicle = agent_main.agent_parser().parse_args(rest).id
    replay = msgspec.msgpack.decode(replay_path(args.replay, vehicle).read_bytes(), type=Replay)

    def build_floor_core(
        cfg: AgentConfig,
        v2: V2VParams,
        identity: Identity,
        ca: x509.Certificate,
        trusted: list[x509.Certificate],
        seed: int,
    ) -> AgentCore:
        return FloorCore(build_agent_core(cfg, v2, identity, ca, trusted, seed), replay)

    # The agent builds its core by this name (``Agent.__init__``): the one part swapped.
    agent_main.build_agent_core = build_floor_core  # type: ignore[attr-defined]
    return agent_main.main(rest)


if __name__ == "__main__":
    raise SystemExit(main())
