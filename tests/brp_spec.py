"""The BRP spec's workphase table (shared/specs/brp-robot-protocol.md), written out for the tests.

Kept apart from ``navapp.robot.protocol.FORBIDDEN_TRANSITIONS`` so that a change to the
module's copy is caught by the protocol and link tests.
"""

from __future__ import annotations

from navapp.robot.protocol import Workphase

W = Workphase

#: From -> may not go to, outside EMERGENCY.
SPEC_FORBIDDEN = {
    W.START_UP: {W.PLANNING, W.TARGETING, W.MOVE_TO_TARGET},
    W.CALIBRATION: {W.TARGETING, W.MOVE_TO_TARGET},
    W.PLANNING: {W.MOVE_TO_TARGET},
    W.MANUAL: {W.CALIBRATION, W.PLANNING, W.TARGETING, W.MOVE_TO_TARGET},
    W.STOP: {W.TARGETING, W.MOVE_TO_TARGET},
    W.TARGETING: set(),
    W.MOVE_TO_TARGET: set(),
}


def spec_allows(current: Workphase, requested: Workphase) -> bool:
    """The spec's verdict outside EMERGENCY: staying, STOP and EMERGENCY always; else the table."""
    if requested in (current, W.STOP, W.EMERGENCY):
        return True
    return requested not in SPEC_FORBIDDEN[current]
