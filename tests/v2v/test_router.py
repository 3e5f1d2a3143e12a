"""platoon-keys and platoon-router: mTLS and the per-vehicle ACL, with certificates made here."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh

from platoon.v2v.router import config_json5, router_config
from platoon.v2v.zenoh_io import free_tcp_port

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[2]


def keys(folder: Path, vehicles: str) -> None:
    p = subprocess.run(
        [str(BIN / "platoon-keys"), "init", str(folder), "--platoon", "p1", "--vehicles", vehicles],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 0, p.stderr


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("certs")
    keys(d, "1,2")
    return d


@pytest.fixture(scope="module")
def router(certs: Path) -> Iterator[int]:
    port = free_tcp_port()
    proc = subprocess.Popen(
        [str(BIN / "platoon-router"), "--certs", str(certs), "--listen", f"tls/127.0.0.1:{port}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert "listening" in line, proc.stderr.read() if proc.stderr else line
    yield port
    proc.terminate()
    assert proc.wait(timeout=10) == 0


def client(port: int, ca: Path, cert_dir: Path | None, stem: str | None) -> zenoh.Session:
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"client"')
    cfg.insert_json5("connect/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
    cfg.insert_json5("connect/timeout_ms", "1500")
    cfg.insert_json5("scouting/multicast/enabled", "false")
    tls = {"root_ca_certificate": str(ca), "enable_mtls": True, "verify_name_on_connect": False}
    if cert_dir is not None and stem is not None:
        tls["connect_certificate"] = str(cert_dir / f"{stem}.pem")
        tls["connect_private_key"] = str(cert_dir / f"{stem}.key")
    cfg.insert_json5("transport/link/tls", json.dumps(tls))
    return zenoh.open(cfg)


def _settle(arrived: Callable[[], bool]) -> None:
    """Wait up to 5 s for what is expected, then 0.5 s more for anything that should not come."""
    deadline = time.monotonic() + 5
    while not arrived() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)


@pytest.mark.realtime
def test_authorised_bsm_delivered_impersonation_dropped(router: int, certs: Path) -> None:
    veh1 = client(router, certs / "ca.pem", certs, "veh-1")
    veh2 = client(router, certs / "ca.pem", certs, "veh-2")
    try:
        got: list[tuple[str, bytes]] = []
        members: list[str] = []
        veh2.declare_subscriber(
            "platoon/p1/veh/*/bsm", lambda s: got.append((str(s.key_expr), s.payload.to_bytes()))
        )
        veh2.liveliness().declare_subscriber(  # history: tokens the router knew before it
            "platoon/p1/member/*", lambda s: members.append(str(s.key_expr)), history=True
        )
        tokens = [  # kept: a token dropped is a token undeclared
            veh1.liveliness().declare_token("platoon/p1/member/1"),
            veh1.liveliness().declare_token("platoon/p1/member/2"),  # not its own: denied
        ]
        time.sleep(1.0)
        veh1.put("platoon/p1/veh/1/bsm", b"own key")
        veh1.put("platoon/p1/veh/2/bsm", b"under vehicle 2's key")
        _settle(lambda: bool(got and members))
        assert got == [("platoon/p1/veh/1/bsm", b"own key")]
        assert set(members) == {"platoon/p1/member/1"} and len(tokens) == 2
    finally:
        veh1.close()
        veh2.close()


@pytest.mark.realtime
def test_simulator_traffic_only_from_the_simulator_and_each_cars_own_agent(
    router: int, certs: Path
) -> None:
    """The simulator's CAN transport through a secure router: CN ``sim`` writes the cars' side
    and its liveliness, vehicle k only its own agent's side; nobody else either."""
    sim = client(router, certs / "ca.pem", certs, "sim")
    veh1 = client(router, certs / "ca.pem", certs, "veh-1")
    veh2 = client(router, certs / "ca.pem", certs, "veh-2")
    try:
        got: list[tuple[str, bytes]] = []
        world: list[str] = []
        for s in (sim, veh2):
            s.declare_subscriber(
                "platoon/p1/sim/**", lambda x: got.append((str(x.key_expr), x.payload.to_bytes()))
            )
        veh2.liveliness().declare_subscriber(  # history: tokens the router knew before it
            "platoon/p1/sim/world", lambda x: world.append(str(x.key_expr)), history=True
        )
        tokens = [  # kept: a token dropped is a token undeclared
            sim.liveliness().declare_token("platoon/p1/sim/world"),
            veh1.liveliness().declare_token("platoon/p1/sim/world"),  # not the simulator: denied
        ]
        time.sleep(1.0)
        sim.put("platoon/p1/sim/can/rx", b"frames for every car")
        veh1.put("platoon/p1/sim/veh/1/can/tx", b"vehicle 1's commands")
        veh1.put("platoon/p1/sim/veh/2/can/tx", b"commands for vehicle 2")  # denied
        veh1.put("platoon/p1/sim/can/rx", b"fake sensor frames")  # denied
        _settle(lambda: len(got) >= 3 and bool(world))
        assert sorted(set(got)) == [
            ("platoon/p1/sim/can/rx", b"frames for every car"),
            ("platoon/p1/sim/veh/1/can/tx", b"vehicle 1's commands"),
        ]
        assert world == ["platoon/p1/sim/world"] and len(tokens) == 2
    finally:
        for s in (sim, veh1, veh2):
            s.close()


def test_client_without_certificate_cannot_connect(router: int, certs: Path) -> None:
    with pytest.raises(zenoh.ZError):
        client(router, certs / "ca.pem", None, None)


def test_client_from_another_ca_cannot_connect(router: int, certs: Path, tmp_path: Path) -> None:
    keys(tmp_path / "other", "1")
    with pytest.raises(zenoh.ZError):
        client(router, certs / "ca.pem", tmp_path / "other", "veh-1")


def test_deploy_config_is_the_generated_one_and_zenoh_reads_it(tmp_path: Path) -> None:
    keys(tmp_path, "0,1,2,3,4,5,6,7")
    text = (REPO / "deploy" / "zenoh" / "router.json5").read_text()
    body = "\n".join(line for line in text.splitlines() if not line.startswith("//"))
    expected = router_config(
        tmp_path, ["tls/0.0.0.0:7447"], cert_dir_in_config="/etc/platoon/certs"
    )
    assert json.loads(body) == json.loads(config_json5(expected))
    zenoh.Config.from_json5(text)  # comments and all


def test_keys_cli_bad_input(tmp_path: Path) -> None:
    for args in (["--vehicles", "1,x"], ["--vehicles", "1,1"], ["--vehicles", "70000"]):
        p = subprocess.run(
            [str(BIN / "platoon-keys"), "init", str(tmp_path / "k"), "--platoon", "p1", *args],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr
    p = subprocess.run(
        [str(BIN / "platoon-router"), "--certs", str(tmp_path / "none")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr
