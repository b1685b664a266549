"""ArduPilot scripting's per-call instruction budget, and how many neurons one tick may
evaluate inside it (docs/embedded.md, "Lua"). Shared by the generator and its parity gate."""
from __future__ import annotations

#: ArduPilot's SCR_VM_I_COUNT default: VM instructions one scripting call may run
VM_BUDGET = 10_000
#: the share of the budget the network may take in one call; the rest is the encoder, the shield
#: and the glue's own work (MAVLink parsing, the world state)
NETWORK_SHARE = 0.6
#: ... and when the whole network fits in this share, the whole decision runs in one call
WHOLE_SHARE = 0.7


def _row_cost(n_in: int) -> int:
    """VM instructions of one neuron: ~6 per input (measured in tests/export/test_lua_target.py) + the row's set-up."""
    return 6 * n_in + 20


def rows_per_tick(shapes) -> int:
    """Neurons per ArduPilot tick for layers shaped [(n_in, n_out), ...]: all of them (one call
    per decision) when the whole network fits WHOLE_SHARE of the budget, else as many of the
    widest rows as fit NETWORK_SHARE."""
    shapes = [(int(a), int(b)) for a, b in shapes]
    if sum(n_out * _row_cost(n_in) for n_in, n_out in shapes) <= WHOLE_SHARE * VM_BUDGET:
        return sum(n_out for _, n_out in shapes)
    return max(1, int(NETWORK_SHARE * VM_BUDGET // _row_cost(max(n_in for n_in, _ in shapes))))
