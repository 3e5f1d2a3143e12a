"""The dashboard's frame against the recording's contract: one set of field names."""

from __future__ import annotations

import math

import msgspec

from platoon.dashboard.frame import _ATTR, COLUMNS, Snapshot, VehicleRow, build_frame, state_view
from platoon.sim.outputs.run_mcap import STATE_SCHEMA, VehicleState, VehicleStateBase

SHARED = VehicleStateBase.__struct_fields__


def test_the_row_and_the_recorded_state_share_their_fields_and_the_schema_has_them() -> None:
    """A recorded state and a dashboard row start with the same 13 fields, in order; the
    schema of the recording lists the state's fields; the frame's columns are the row's
    (each once)."""
    assert len(SHARED) == 13
    assert VehicleState.__struct_fields__ == (*SHARED, "throttle", "brake_mps2")
    assert VehicleRow.__struct_fields__[: len(SHARED)] == SHARED
    assert tuple(STATE_SCHEMA["properties"]) == VehicleState.__struct_fields__
    columns = [_ATTR.get(c, c) for c in COLUMNS]
    assert sorted(columns) == sorted(VehicleRow.__struct_fields__)


def test_a_recorded_state_becomes_a_row_and_a_frame_field_for_field() -> None:
    """A state as run.mcap carries it (JSON, NaN as null) converts to a row by name, and the
    row's values reach the frame and /api/state under the same names."""
    state = VehicleState(
        12.5, 3, 2, "cacc", 101.0, 24.0, -0.25, -0.2, 15.5, 15.0, 0.5, 0.6, math.nan, 0.1, 0.0
    )
    data = msgspec.json.decode(msgspec.json.encode(state))
    assert data["ttc_s"] is None and "throttle" in data
    row = msgspec.convert(data, VehicleRow)
    for name in SHARED:
        want = getattr(state, name)
        assert getattr(row, name) == (None if want != want else want), name
    frame = build_frame(Snapshot([row]), seq=1, stamp_ns=0, source="replay")
    view = state_view(frame)["vehicles"][0]
    assert view["id"] == 3 and view["v_mps"] == 24.0 and view["gap_m"] == 15.5
    assert frame["veh_t_s"] == [12.5] and frame["ttc_s"] == [None]
