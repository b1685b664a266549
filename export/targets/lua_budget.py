"""ArduPilot scripting's per-call instruction budget, and how many neurons one tick may
evaluate inside it (docs/embedded.md, "Lua"). Shared by the generator and its parity gate."""
from __future__ import annotations

#: ArduPilot's SCR_VM_I_COUNT default: VM instructions one scripting call may run
VM_BUDGET = 10_000


def rows_per_tick(widest_input: int) -> int:
    """Neurons per ArduPilot tick: the widest row costs ~6 VM instructions per input, so
    rows x 6 x width stays well inside VM_BUDGET (measured in tests/export/test_lua_target.py)."""
    return max(1, int(0.6 * VM_BUDGET // (6 * widest_input + 20)))
