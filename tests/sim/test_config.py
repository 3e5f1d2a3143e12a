"""The run configuration's command-line table (``platoon.sim.config.OPTIONS``): each row sets
the field it names and nothing else, its text converts to that field's type, and a value out of
range is refused by the field's own msgspec constraint, in a line naming the option."""

from __future__ import annotations

import msgspec
import pytest

from platoon.cmdline import finite, integer
from platoon.config import field_paths, get_field
from platoon.errors import ConfigError
from platoon.sim.config import OPTION, OPTIONS, SimConfig, option_named, with_options

# A valid value other than the default for every row that takes text (a row added to the table
# without one here fails test_every_row_sets_its_field_and_nothing_else).
SAMPLE = {
    "vehicles": "4",
    "scenario": "urban",
    "leader-profile": "leader.csv",
    "road": "s-curves",
    "controller": "acc",
    "headway": "0.8",
    "lookahead": "2",
    "lookahead-topology": "pred+leader",
    "leader": "driven",
    "duration": "7",
    "seed": "3",
    "backend": "inproc",
    "fault": "v2v-blackout:1-2",
    "maneuver": "leave:3@12",
    "platoon": "p7",
    "vehicle-models": "truck-40t",
    "latency-ms": "50",
    "jitter-ms": "5",
    "loss": "0.2",
    "burst-len": "3",
    "bsm-hz": "20",
}
PATHS = field_paths(SimConfig)


def given(name: str) -> object:
    """The row's value as platoon-sim's parser hands it on: its SAMPLE text converted (a list
    of one for a repeatable row), or the flag's value."""
    o = OPTION[name]
    if o.parse is None:
        return o.flag
    value = o.parse(SAMPLE[name])
    return [value] if o.repeat else value


def test_each_row_names_a_field_of_its_own() -> None:
    assert len(OPTION) == len(OPTIONS)
    assert len({o.path for o in OPTIONS}) == len(OPTIONS)
    assert {o.path for o in OPTIONS} <= set(PATHS)


@pytest.mark.parametrize("name", [o.name for o in OPTIONS])
def test_every_row_sets_its_field_and_nothing_else(name: str) -> None:
    o = OPTION[name]
    default = SimConfig()
    config = with_options(default, {name: given(name)})
    changed = {p for p in PATHS if get_field(config, p) != get_field(default, p)}
    assert changed == {o.path}


@pytest.mark.parametrize("name", [o.name for o in OPTIONS if o.parse is not None])
def test_a_rows_text_converts_to_its_fields_type(name: str) -> None:
    """A float field's text is a finite number, an int field's an integer, a text field's the
    text: never msgspec's lax conversion behind the row's back (``inf`` would pass a float's
    ``ge`` constraint; ``8.0`` would be a vehicle count)."""
    o = OPTION[name]
    field = PATHS[o.path]
    if isinstance(field, msgspec.inspect.UnionType):  # X | None
        (field,) = [t for t in field.types if not isinstance(t, msgspec.inspect.NoneType)]
    if isinstance(field, msgspec.inspect.ListType) and not o.repeat:  # a comma list of names
        assert isinstance(field.item_type, msgspec.inspect.StrType)
        assert o.parse(SAMPLE[name] + ",fusion") == [SAMPLE[name], "fusion"]
        return
    if isinstance(field, msgspec.inspect.ListType):  # a repeatable row: one item each time
        assert o.repeat
        field = field.item_type
    expected = {
        msgspec.inspect.FloatType: finite,
        msgspec.inspect.IntType: integer,
    }.get(type(field))
    if expected is not None:
        assert o.parse is expected
    else:
        assert isinstance(field, msgspec.inspect.StrType | msgspec.inspect.LiteralType)
        assert isinstance(o.parse(SAMPLE[name]), str)


def test_a_repeatable_option_adds_to_the_configurations_list() -> None:
    base = msgspec.structs.replace(SimConfig(), faults=["v2v-blackout:1-2"])
    config = with_options(base, {"fault": ["kill-agent:1@3"], "loss": None})
    assert config.faults == ["v2v-blackout:1-2", "kill-agent:1@3"]
    assert with_options(base, {"fault": []}) == base  # none given: the list as it was


def test_names_are_platoon_sims_with_dashes_or_a_fields_underscores() -> None:
    assert option_named("latency-ms") is option_named("latency_ms") is OPTION["latency-ms"]
    assert option_named("v2v.latency_ms") is None


@pytest.mark.parametrize(
    ("name", "value", "line"),
    [
        # The numbers are the Structs' msgspec.Meta constraints, nothing written beside them.
        ("vehicles", 1, "--vehicles: expected >= 2, got 1"),  # SimConfig: 2 <= vehicles
        ("vehicles", 2000, "--vehicles: expected <= 1024, got 2000"),  # ... <= 1024
        ("headway", 0.0, "--headway: expected > 0.0, got 0.0"),  # UpperParams: Pos
        ("duration", -1.0, "--duration: expected > 0.0, got -1.0"),
        ("loss", 1.5, "--loss: expected <= 1.0, got 1.5"),  # V2VParams: 0 <= loss <= 1
        ("burst-len", 0.5, "--burst-len: expected >= 1.0, got 0.5"),
        ("bsm-hz", 200.0, "--bsm-hz: expected <= 100.0, got 200.0"),
        ("latency-ms", -1.0, "--latency-ms: expected >= 0.0, got -1.0"),
        ("lookahead", 0, "--lookahead: expected >= 1, got 0"),
        ("controller", "pid", "--controller: expected one of acc, cacc, got 'pid'"),
        ("backend", "cloud", "--backend: expected one of inproc, process, got 'cloud'"),
    ],
)
def test_a_value_out_of_range_is_refused_by_its_fields_constraint(
    name: str, value: object, line: str
) -> None:
    with pytest.raises(ConfigError) as exc:
        with_options(SimConfig(), {"seed": 3, name: value})
    assert str(exc.value) == line
