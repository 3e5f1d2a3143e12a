"""platoon-sim's command line against the table of configuration options: every option that
sets a field of the run configuration is a row of ``platoon.sim.config.OPTIONS``, and sets the
row's field."""

from __future__ import annotations

import argparse

import pytest

from platoon.config import field_paths, get_field
from platoon.sim.config import OPTION, OPTIONS, SimConfig
from platoon.sim.main import build_sim_config, sim_parser
from tests.sim.test_config import SAMPLE

# platoon-sim's options that are the run's, not the configuration's, each with a value it
# takes (None: a flag). --config is the one that sets many fields: a whole file.
NOT_CONFIGURATION = {
    "--realtime": None,
    "--external-agents": None,
    "--certs": "keys",
    "--zenoh-connect": "tcp/127.0.0.1:7447",
    "--zenoh-listen": "tcp/127.0.0.1:7448",
    "--zenoh-config": "zenoh.json5",
    "--zenoh-mode": "client",
    "--out": "run",
    "--json": None,
    "--dashboard": None,
    "--dashboard-port": "8000",
    "--pace": "2",
}


def long_options(parser: argparse.ArgumentParser) -> set[str]:
    return {s for a in parser._actions for s in a.option_strings if s.startswith("--")}


def test_every_option_is_a_row_of_the_table_or_the_runs_own() -> None:
    rows = {f"--{o.name}" for o in OPTIONS}
    assert long_options(sim_parser()) == rows | set(NOT_CONFIGURATION) | {"--help", "--config"}


@pytest.mark.parametrize("option", sorted(NOT_CONFIGURATION))
def test_an_option_outside_the_table_sets_no_field(option: str) -> None:
    value = NOT_CONFIGURATION[option]
    argv = [option] if value is None else [option, value]
    assert build_sim_config(sim_parser().parse_args(argv)) == SimConfig()


@pytest.mark.parametrize("name", [o.name for o in OPTIONS])
def test_a_rows_option_sets_the_rows_field_and_nothing_else(name: str) -> None:
    o = OPTION[name]
    argv = [f"--{name}"] if o.parse is None else [f"--{name}", SAMPLE[name]]
    config = build_sim_config(sim_parser().parse_args(argv))
    default = SimConfig()
    changed = {p for p in field_paths(SimConfig) if get_field(config, p) != get_field(default, p)}
    assert changed == {o.path}
