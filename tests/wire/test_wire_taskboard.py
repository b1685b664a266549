"""wire.taskboard: the task-progress carrier, encoded by the fleet and decoded by the companion."""
from __future__ import annotations

from pymavlink.dialects.v20 import common as M

from wire import taskboard
from wire.framing import FrameReader


def _through_the_wire(msgs) -> list:
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    data = b""
    for m in msgs:
        data += bytes(m.pack(mav))
        mav.seq = (mav.seq + 1) % 256
    return [f.msg for f in FrameReader().read(data)]


def test_encode_then_decode_gives_the_same_board():
    tasks = [(taskboard.cell_index(1, 2, 5), 3), (taskboard.cell_index(4, 0, 5), 0), (24, 7)]
    msgs = _through_the_wire(taskboard.encode(12_345, tasks))
    assert [taskboard.message_name(m) for m in msgs] == ["TASKS", "T0_CELL", "T0_REM", "T1_CELL", "T1_REM",
                                                        "T2_CELL", "T2_REM"]
    board = taskboard.TaskBoard()
    for m in msgs:
        assert board.apply(taskboard.message_name(m), m.value, m.time_boot_ms, now=1.0) is None
    assert board.complete() and board.count == 3 and board.updated_at == 1.0
    assert board.cells == {0: 7, 1: 20, 2: 24} and board.remaining == {0: 3, 1: 0, 2: 7}


def test_every_name_fits_the_10_character_field():
    names = [taskboard.cell_name(j) for j in range(taskboard.MAX_TASKS)]
    names += [taskboard.remaining_name(j) for j in range(taskboard.MAX_TASKS)]
    assert max(len(n) for n in names) <= 10
    msgs = _through_the_wire(taskboard.encode(0, [(1, 1)] * taskboard.MAX_TASKS))
    assert taskboard.message_name(msgs[-1]) == "T255_REM"


def test_stale_invalid_and_unknown_values_are_refused_with_a_reason():
    board = taskboard.TaskBoard()
    assert board.apply("T0_REM", 2, 2000, 0.0) is None
    assert board.apply("T0_REM", 5, 1000, 0.0) == "stale_task_values"  # older value arriving late
    assert board.remaining == {0: 2}
    assert board.apply("TASKS", 0, 3000, 0.0) == "invalid_values"
    assert board.apply("TASKS", taskboard.MAX_TASKS + 1, 3000, 0.0) == "invalid_values"
    assert board.apply("T300_CELL", 1, 3000, 0.0) == "invalid_values"
    assert board.apply("T1_CELL", -1, 3000, 0.0) == "invalid_values"
    assert board.apply("T1_REM", taskboard.MAX_REMAINING + 1, 3000, 0.0) == "invalid_values"
    for name in ("T_CELL", "TX_REM", "T1_FOO", "BATT", "T1_CELLS"):
        assert board.apply(name, 1, 3000, 0.0) == "unknown_names"
    assert not board.complete() and board.count is None
