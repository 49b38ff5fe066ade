"""The memory budget of one run: a run whose arrays would not fit is refused before it starts.

The commands and the Python API both check a run's estimated size here (``check_memory``), so
one flag value or argument cannot exhaust the machine's memory (docs/reliability.md).
"""

from __future__ import annotations

# A run whose arrays would need more than this is refused before it starts (estimate below).
MEMORY_BUDGET_BYTES = 2 * 1024**3


class MemoryBudgetError(ValueError):
    """A run whose state would not fit in the memory budget; the message says what to lower."""


def check_memory(what: str, n_numbers: float, hint: str) -> None:
    """Refuse a run whose state needs ``n_numbers`` float64 values over the memory budget."""
    need = 8.0 * float(n_numbers)
    if not need <= MEMORY_BUDGET_BYTES:
        raise MemoryBudgetError(
            f"{what} would need about {need / 1024**3:.3g} GiB of memory (limit "
            f"{MEMORY_BUDGET_BYTES / 1024**3:g} GiB): {hint}")
