"""BRP workphase rules as pure functions: the spec's table, EMERGENCY, calibration, query ids."""

from __future__ import annotations

import itertools

import pytest
from brp_spec import SPEC_FORBIDDEN, spec_allows

from navapp.robot.protocol import (
    FORBIDDEN_TRANSITIONS,
    REQUESTABLE,
    Code,
    QueryIdFactory,
    Workphase,
    WorkphaseMachine,
    parse_workphase,
    query_id_from_device,
    transition_verdict,
)

W = Workphase

NON_EMERGENCY = [p for p in REQUESTABLE if p is not W.EMERGENCY]


@pytest.mark.parametrize(
    ("current", "requested"), list(itertools.product(NON_EMERGENCY, REQUESTABLE))
)
def test_table_outside_emergency(current, requested):
    v = transition_verdict(current, requested, calibrated=True)
    assert v.allowed is spec_allows(current, requested)
    assert v.code is (Code.OK if v.allowed else Code.ACCESS_DENIED)
    assert (v.current, v.requested) == (current, requested)


def test_module_table_matches_spec():
    for phase, forbidden in SPEC_FORBIDDEN.items():
        assert FORBIDDEN_TRANSITIONS[phase] == forbidden


@pytest.mark.parametrize(
    ("came_from", "requested"), list(itertools.product(NON_EMERGENCY, REQUESTABLE))
)
def test_emergency_goes_back_only_where_it_came_from(came_from, requested):
    v = transition_verdict(W.EMERGENCY, requested, came_from=came_from, calibrated=True)
    allowed = requested in (came_from, W.STOP, W.EMERGENCY)
    assert v.allowed is allowed
    assert v.code is (Code.OK if allowed else Code.ACCESS_DENIED)


def test_targeting_before_calibration_is_not_ready():
    v = transition_verdict(W.PLANNING, W.TARGETING, calibrated=False)
    assert not v.allowed and v.code is Code.NOT_READY
    # A forbidden transition stays "access denied" even without calibration.
    v = transition_verdict(W.START_UP, W.TARGETING, calibrated=False)
    assert v.code is Code.ACCESS_DENIED


def test_undefined_only_starts_up():
    allowed = {p for p in REQUESTABLE if transition_verdict(W.UNDEFINED, p).allowed}
    assert allowed == {W.START_UP, W.STOP, W.EMERGENCY}
    assert not transition_verdict(W.START_UP, W.UNDEFINED).allowed


def test_machine_stays_on_refusal_and_remembers_emergency_origin():
    m = WorkphaseMachine()
    assert m.request(W.START_UP).allowed
    refused = m.request(W.PLANNING)
    assert refused.code is Code.ACCESS_DENIED and m.current is W.START_UP
    assert m.request(W.CALIBRATION).allowed
    m.calibrated = True
    assert m.request(W.PLANNING).allowed
    assert m.request(W.TARGETING).allowed
    assert m.request(W.EMERGENCY).allowed
    assert m.came_from is W.TARGETING
    # EMERGENCY to itself keeps the origin.
    assert m.request(W.EMERGENCY).allowed and m.came_from is W.TARGETING
    assert m.request(W.PLANNING).code is Code.ACCESS_DENIED
    assert m.current is W.EMERGENCY
    assert m.request(W.TARGETING).allowed
    assert m.current is W.TARGETING and m.came_from is None


def test_machine_emergency_then_stop_forgets_origin():
    m = WorkphaseMachine()
    m.request(W.START_UP)
    m.request(W.EMERGENCY)
    assert m.request(W.STOP).allowed
    assert m.came_from is None
    assert m.request(W.START_UP).allowed


def test_parse_workphase():
    assert parse_workphase("TARGETING") is W.TARGETING
    assert parse_workphase(" STOP\x00") is W.STOP
    assert parse_workphase("targeting") is None
    assert parse_workphase("FLY") is None


def test_query_id_from_device():
    assert query_id_from_device("ACK_123", "ACK_") == "123"
    assert query_id_from_device("ACK_", "ACK_") is None
    assert query_id_from_device("CMD_1", "ACK_") is None


def test_query_ids_unique_and_short_with_a_stuck_clock():
    ids = QueryIdFactory(clock=lambda: 1_700_000_000.25)
    made = [ids() for _ in range(2000)]
    assert len(set(made)) == len(made)
    assert all(len(i) == 12 and i.isdigit() for i in made)
    assert made[0] == "221320250000"  # 22:13:20.250000 UTC
    assert len("NPOS_" + made[-1]) <= 20


def test_query_ids_follow_the_clock():
    t = [100.0]
    ids = QueryIdFactory(clock=lambda: t[0])
    a = ids()
    t[0] = 100.5
    b = ids()
    t[0] = 99.0  # clock stepped back: still increasing
    c = ids()
    assert a == "000140000000" and b == "000140500000"
    assert c > b
