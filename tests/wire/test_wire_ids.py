"""wire.ids: the numbers of docs/mavlink.md agree with pymavlink's dialects."""
from __future__ import annotations

import json

from pymavlink.dialects.v20 import ardupilotmega as APM
from pymavlink.dialects.v20 import common as M

from wire.ids import (COMPANION_COMPONENT, POSITION_IGNORED_BITS, POSITION_ONLY_MASK, VEHICLE_COMPONENT, CommandState,
                      CopterMode, LinkDirection, sysid_of)


def test_components_and_system_ids():
    assert (VEHICLE_COMPONENT, COMPANION_COMPONENT) == (1, 191)
    assert COMPANION_COMPONENT == M.MAV_COMP_ID_ONBOARD_COMPUTER and VEHICLE_COMPONENT == M.MAV_COMP_ID_AUTOPILOT1
    assert [sysid_of(k) for k in range(3)] == [1, 2, 3]


def test_copter_modes_are_ardupilots_numbers():
    for mode in CopterMode:
        assert getattr(APM, f"COPTER_MODE_{mode.name}") == mode.value


def test_the_position_only_mask_ignores_everything_but_position():
    T = M
    ignored = (T.POSITION_TARGET_TYPEMASK_VX_IGNORE | T.POSITION_TARGET_TYPEMASK_VY_IGNORE
               | T.POSITION_TARGET_TYPEMASK_VZ_IGNORE | T.POSITION_TARGET_TYPEMASK_AX_IGNORE
               | T.POSITION_TARGET_TYPEMASK_AY_IGNORE | T.POSITION_TARGET_TYPEMASK_AZ_IGNORE
               | T.POSITION_TARGET_TYPEMASK_YAW_IGNORE | T.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
    assert POSITION_ONLY_MASK == ignored == 0x0DF8
    assert not POSITION_ONLY_MASK & POSITION_IGNORED_BITS
    assert POSITION_IGNORED_BITS == (T.POSITION_TARGET_TYPEMASK_X_IGNORE | T.POSITION_TARGET_TYPEMASK_Y_IGNORE
                                     | T.POSITION_TARGET_TYPEMASK_Z_IGNORE)


def test_string_enums_keep_their_words_in_reports():
    assert LinkDirection("up") is LinkDirection.UP and LinkDirection.DOWN == "down"
    assert json.dumps({LinkDirection.UP.value: 1, "state": CommandState.GAVE_UP}) == '{"up": 1, "state": "gave_up"}'
    assert str(CommandState.ACKED) == "acked" and CommandState.REJECTED == "rejected"
