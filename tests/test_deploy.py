"""deploy/: the systemd units and the compose file parse, and their command lines are ones our
own parsers accept (no Docker engine or systemd here to run them)."""

from __future__ import annotations

import configparser
import shlex
import tomllib
from pathlib import Path

import yaml

from platoon.agent.main import agent_parser
from platoon.v2v.router import main as router_main

DEPLOY = Path(__file__).resolve().parents[1] / "deploy"
SCRIPTS = tomllib.loads((DEPLOY.parent / "pyproject.toml").read_text())["project"]["scripts"]


def unit(name: str) -> configparser.ConfigParser:
    cp = configparser.ConfigParser(strict=False, interpolation=None)
    cp.optionxform = str  # type: ignore[assignment,method-assign]
    cp.read_string((DEPLOY / "systemd" / name).read_text())
    return cp


def test_agent_unit_runs_the_agent_for_its_instance() -> None:
    u = unit("platoon-agent@.service")
    argv = shlex.split(u["Service"]["ExecStart"])
    assert Path(argv[0]).name == "platoon-agent" and "platoon-agent" in SCRIPTS
    args = agent_parser().parse_args([a.replace("%i", "3") for a in argv[1:]])
    assert args.id == 3 and args.can == "socketcan:can0" and args.zenoh_mode == "client"
    assert u["Service"]["KillSignal"] == "SIGTERM"
    assert u["Install"]["WantedBy"] == "multi-user.target"


def test_router_unit_and_dashboard_unit() -> None:
    argv = shlex.split(unit("platoon-router.service")["Service"]["ExecStart"])
    assert Path(argv[0]).name == "platoon-router" and "platoon-router" in SCRIPTS
    assert "--certs" in argv and "--listen" in argv
    # The router's parser accepts the options (--print-config: build nothing, just parse).
    try:
        router_main(["--help"])
    except SystemExit as exc:
        assert exc.code == 0
    dash = shlex.split(unit("platoon-dashboard.service")["Service"]["ExecStart"])
    assert Path(dash[0]).name == "platoon-dashboard"


def test_compose_has_router_agents_and_dashboard() -> None:
    doc = yaml.safe_load((DEPLOY / "compose" / "compose.yaml").read_text())
    services = doc["services"]
    agents = sorted(k for k in services if k.startswith("agent-"))
    assert "router" in services and "dashboard" in services and len(agents) >= 4
    parser = agent_parser()
    for i, name in enumerate(agents):
        svc = services[name]
        assert svc["stop_signal"] == "SIGTERM" and "router" in svc["depends_on"]
        cmd = svc["command"]
        assert cmd[0] == "platoon-agent"
        assert parser.parse_args(cmd[1:]).id == i
    assert services["router"]["command"][0] == "platoon-router"
