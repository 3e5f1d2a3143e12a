"""Several hosts: a router, the world and two hosts of agents, each in its own network namespace.

The hosts are Linux network namespaces joined by veth pairs to a bridge (in a fifth namespace,
the switch), so nothing crosses loopback: the world and the agents are Zenoh clients of a
``platoon-router`` on another host, as in a deployment across machines. The agents run the
command lines the world prints for ``--external-agents``. The run must give the same summary as
the single-host run (every agent spawned by ``platoon-sim`` on loopback).
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
SUBNET = "10.77.0"
HOSTS = {"router": 1, "world": 2, "cars-a": 3, "cars-b": 4}
ROUTER = f"tcp/{SUBNET}.1:7447"
VEHICLES, DURATION_S = 6, 10.0
RUN = [
    "--vehicles", str(VEHICLES), "--duration", str(DURATION_S), "--latency-ms", "20",
    "--loss", "0.05", "--json",
]  # fmt: skip


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)


class Hosts:
    """Network namespaces ``<prefix>-<host>`` on one bridge, 10.77.0.<n>/24 each."""

    def __init__(self) -> None:
        self.prefix = f"plt{os.getpid() % 100000}"
        self.switch = f"{self.prefix}-sw"
        self.made: list[str] = []

    def ns(self, host: str) -> str:
        return f"{self.prefix}-{host}"

    def _must(self, *args: str) -> None:
        r = _ip(*args)
        if r.returncode != 0:
            raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")

    def up(self) -> None:
        self._must("netns", "add", self.switch)
        self.made.append(self.switch)
        self._must("-n", self.switch, "link", "add", "br0", "type", "bridge")
        self._must("-n", self.switch, "link", "set", "br0", "up")
        for host, n in HOSTS.items():
            ns = self.ns(host)
            self._must("netns", "add", ns)
            self.made.append(ns)
            here, there = f"{self.prefix}h{n}", f"{self.prefix}s{n}"
            self._must(
                "link",
                "add",
                here,
                "netns",
                ns,
                "type",
                "veth",
                "peer",
                "name",
                there,
                "netns",
                self.switch,
            )
            self._must("-n", self.switch, "link", "set", there, "master", "br0")
            self._must("-n", self.switch, "link", "set", there, "up")
            self._must("-n", ns, "addr", "add", f"{SUBNET}.{n}/24", "dev", here)
            self._must("-n", ns, "link", "set", here, "up")
            self._must("-n", ns, "link", "set", "lo", "up")

    def down(self) -> None:
        for ns in reversed(self.made):
            _ip("netns", "del", ns)

    def popen(self, host: str, argv: list[str], **kw: object) -> subprocess.Popen[str]:
        env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}")
        # Each host is a fresh machine: nothing inherited from this test process's own Zenoh
        # sessions (open_session sets ZENOH_RUNTIME for the processes it starts).
        env.pop("ZENOH_RUNTIME", None)
        return subprocess.Popen(  # type: ignore[call-overload, no-any-return]
            ["ip", "netns", "exec", self.ns(host), *argv], env=env, text=True, **kw
        )


@pytest.fixture
def hosts() -> Iterator[Hosts]:
    if shutil.which("ip") is None:
        pytest.skip("no `ip` command (Debian's iproute2) on this machine")
    probe = f"plt{os.getpid() % 100000}-probe"
    r = _ip("netns", "add", probe)
    if r.returncode != 0:
        pytest.skip(f"network namespaces are not permitted here: {r.stderr.strip()}")
    _ip("netns", "del", probe)
    h = Hosts()
    try:
        h.up()
        yield h
    finally:
        h.down()


def _without_timing(s: dict) -> dict:  # type: ignore[type-arg]
    return {k: v for k, v in s.items() if k != "timing"}


# The secure deployment only (the suite's time budget): its router, world and agents are the
# plain tcp one's with mutual TLS and the ACL on top.
@pytest.mark.parametrize("link", ["tls"])
def test_router_world_and_agents_on_four_hosts_match_the_single_host_run(
    hosts: Hosts, tmp_path: Path, link: str
) -> None:
    """``tls``: the secure deployment: platoon-keys output, a router with mutual TLS and the
    per-vehicle ACL, the world as CN ``sim`` and each agent under its own certificate."""
    router_ep = ROUTER.replace("tcp/", f"{link}/")
    secure: list[str] = []
    if link == "tls":
        certs = tmp_path / "certs"
        keys = subprocess.run(
            [str(BIN / "platoon-keys"), "init", str(certs), "--platoon", "p1",
             "--vehicles", ",".join(str(i) for i in range(VEHICLES))],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert keys.returncode == 0, keys.stderr
        secure = ["--certs", str(certs)]
    procs: list[subprocess.Popen[str]] = []
    logs = []
    try:
        router = hosts.popen(
            "router",
            ["platoon-router", "--listen", router_ep, *secure],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
        )
        procs.append(router)
        assert router.stdout is not None
        assert "listening" in router.stdout.readline()
        world = hosts.popen(
            "world",
            [
                "platoon-sim",
                *RUN,
                "--external-agents",
                "--zenoh-mode",
                "client",
                "--zenoh-connect",
                router_ep,
                "--out",
                str(tmp_path / "run"),
                *secure,
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        procs.append(world)
        assert world.stderr is not None
        commands = []
        while len(commands) < VEHICLES:
            line = world.stderr.readline()
            assert line, f"platoon-sim ended before printing the agents' commands: {world.wait()}"
            if line.startswith("waiting for: "):
                commands.append(shlex.split(line.removeprefix("waiting for: ")))
        # Half the vehicles on one host, half on another; each is a client of the router.
        for argv in commands:
            assert argv[0] == "platoon-agent"
            assert argv[argv.index("--zenoh-connect") + 1] == router_ep
            vid = int(argv[argv.index("--id") + 1])
            log = open(tmp_path / f"agent-{vid}.log", "w")  # noqa: SIM115 - closed in finally
            logs.append(log)
            procs.append(
                hosts.popen(
                    "cars-a" if vid < VEHICLES // 2 else "cars-b", argv, stdout=log, stderr=log
                )
            )
        out, err = world.communicate(timeout=300)
        assert world.returncode == 0, err
        multi = json.loads(out)
        for p in procs[2:]:
            assert p.wait(timeout=30) == 0  # every agent saw the end of the run and left
    finally:  # processes in a namespace outlive `ip netns del`: none may be left behind
        for p in procs:
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        for log in logs:
            log.close()
    single_run = subprocess.run(
        [str(BIN / "platoon-sim"), *RUN], capture_output=True, text=True, timeout=300
    )
    assert single_run.returncode == 0, single_run.stderr
    single = json.loads(single_run.stdout)
    assert multi["backend"] == single["backend"] == "process"
    assert not multi["collision"] and multi["sim_s"] == pytest.approx(DURATION_S)
    # The followers' V2V statistics reached the world over the network, from both car hosts.
    assert multi["v2v"]["sent"] > 0 and multi["v2v"]["lost"] > 0
    assert _without_timing(multi) == _without_timing(single)
    assert (tmp_path / "run" / "summary.json").exists()
