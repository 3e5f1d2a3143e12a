"""An agent joins with its id alone: its run configuration comes from the world over Zenoh,
signed by the simulator; anything else is refused with one line."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import msgspec
import pytest
import zenoh

from platoon.agent.core import AgentConfig
from platoon.agent.protocol import AgentRunConfig, config_key
from platoon.agent.runconfig import (
    JoinError,
    fetch_run_config,
    nonce_of,
    sign_run_config,
    verify_run_config,
)
from platoon.errors import ConfigError
from platoon.v2v.pki import Identity, Pki, make_platoon_pki, write_pki
from platoon.v2v.zenoh_io import ZenohOptions, free_tcp_port, open_session

PKI = make_platoon_pki("p1", [0, 1, 2, 3])
OTHER = make_platoon_pki("p1", [0, 1])  # another CA, with a simulator of its own
NONCE = bytes(range(16))


def run_for(vid: int, headway: float = 0.6) -> AgentRunConfig:
    cfg = AgentConfig(vehicle_id=vid, predecessor=vid - 1 if vid else None)
    c = cfg.control
    up = msgspec.structs.replace(c.upper, headway_s=headway)
    cfg = msgspec.structs.replace(cfg, control=msgspec.structs.replace(c, upper=up))
    return AgentRunConfig(agent=cfg, run_id="r1", lockstep=True)


def verify(raw: bytes, vid: int = 1, nonce: bytes = NONCE, pki: Pki = PKI) -> AgentRunConfig:
    return verify_run_config(raw, pki.ca.cert, "p1", vid, nonce)


def test_the_simulators_signature_is_accepted() -> None:
    run = run_for(1, headway=0.8)
    assert verify(sign_run_config(run, PKI.simulator, NONCE)) == run


@pytest.mark.parametrize(
    ("signer", "reason"),
    [
        (PKI.vehicles[3], "signed by 'veh-3'"),
        (PKI.router, "signed by 'router'"),
        (PKI.ca, "signed by 'p1 platoon CA'"),
        (OTHER.simulator, "the platoon CA did not issue"),
    ],
)
def test_anyone_but_the_simulator_is_refused(signer: Identity, reason: str) -> None:
    with pytest.raises(ConfigError, match=reason):
        verify(sign_run_config(run_for(1, headway=0.2), signer, NONCE))


def test_a_replayed_or_redirected_or_tampered_configuration_is_refused() -> None:
    raw = sign_run_config(run_for(1), PKI.simulator, NONCE)
    with pytest.raises(ConfigError, match="another query"):
        verify(raw, nonce=bytes(16))  # an answer to an earlier query
    with pytest.raises(ConfigError, match="another query"):
        verify(raw, vid=2)  # vehicle 1's, handed to vehicle 2
    tampered = raw.replace(b"headway_s = 0.6", b"headway_s = 0.2")
    assert tampered != raw
    with pytest.raises(ConfigError, match="signature does not hold"):
        verify(tampered)
    with pytest.raises(ConfigError, match="not a signed configuration"):
        verify(b"\x93garbage")


def test_nonce_of_query_parameters() -> None:
    assert nonce_of(f"nonce={NONCE.hex()}") == NONCE
    assert nonce_of("nonce=zz") is None and nonce_of("nonce=00") is None and nonce_of("") is None


@pytest.fixture
def world() -> Iterator[tuple[str, zenoh.Session]]:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    with open_session(ZenohOptions(listen=[endpoint])) as s:
        yield endpoint, s


def answer_as(session: zenoh.Session, signer: Identity, headway: float) -> zenoh.Queryable[None]:
    def on_query(q: zenoh.Query) -> None:
        nonce = nonce_of(str(q.parameters))
        vid = int(str(q.key_expr).rsplit("/", 1)[1])
        if nonce is not None:
            q.reply(q.key_expr, sign_run_config(run_for(vid, headway), signer, nonce))

    return session.declare_queryable(config_key("p1", "*"), on_query)


def test_fetch_over_zenoh_takes_the_simulators_answer_among_an_impostors(world) -> None:  # type: ignore[no-untyped-def]
    endpoint, s = world
    q1 = answer_as(s, PKI.vehicles[3], 0.2)  # an insider trying to shorten the headway
    with open_session(ZenohOptions(connect=[endpoint])) as other:
        q2 = answer_as(other, PKI.simulator, 0.6)
        time.sleep(0.3)  # both declarations reach the network
        with open_session(ZenohOptions(connect=[endpoint])) as agent:
            run = fetch_run_config(agent, "p1", 2, PKI.ca.cert, timeout_s=10.0)
        q2.undeclare()  # type: ignore[no-untyped-call]
    q1.undeclare()  # type: ignore[no-untyped-call]
    assert run.agent.vehicle_id == 2 and run.agent.control.upper.headway_s == 0.6


def test_fetch_with_nobody_answering_gives_up_saying_why(world) -> None:  # type: ignore[no-untyped-def]
    endpoint, _ = world
    with (
        open_session(ZenohOptions(connect=[endpoint])) as agent,
        pytest.raises(JoinError, match="no run configuration for vehicle 1"),
    ):
        fetch_run_config(agent, "p1", 1, PKI.ca.cert, timeout_s=1.0)


def test_an_agent_handed_an_impostors_configuration_exits_2_with_one_line(
    world,
    tmp_path: Path,  # type: ignore[no-untyped-def]
) -> None:
    """platoon-agent --id 1 --certs DIR --zenoh-connect E, as on another host; the only answer
    is signed by vehicle 3's key."""
    endpoint, s = world
    certs = tmp_path / "certs"
    write_pki(certs, PKI)
    q = answer_as(s, PKI.vehicles[3], 0.2)
    try:
        p = subprocess.run(
            [sys.executable, "-m", "platoon.agent.main", "--id", "1", "--certs", str(certs),
             "--zenoh-connect", endpoint, "--join-timeout", "20"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    finally:
        q.undeclare()  # type: ignore[no-untyped-call]
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "signed by 'veh-3'" in lines[0], p.stderr


def test_a_joined_agent_runs_on_the_worlds_configuration(tmp_path: Path) -> None:
    """The process backend's agents get nothing but --id, --certs and the endpoint."""
    from platoon.sim.backends.driver import run_rounds
    from platoon.sim.backends.process import ProcessHost
    from tests.conftest import sim_config

    run = ProcessHost(sim_config(vehicles=2, duration_s=1.0), workdir=tmp_path)
    argv = run.argv(1)
    assert "--config" not in argv and "--lockstep" not in argv
    assert argv[argv.index("--id") + 1] == "1"
    result = run_rounds(run.world, run)
    assert not result.collision and result.steps == 100
    assert set(run.reports.received) >= {1}  # (the leader reports too)
