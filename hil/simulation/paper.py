"""The paper's Table 3 (round trajectory) and Table 4 (sudden transitions),
as data, keyed like :data:`hil.simulation.metrics.METRIC_KEYS`. CT is the
paper's computation time on an i7-10875H; MO (memory) is given for
completeness. ``None``: not reported (Table 4 has no CT, MO or TST rows)."""
from __future__ import annotations

from typing import Any

TABLE_3_ROUND: dict[str, dict[str, Any]] = {
    "et-acc": {"mte_le_m": 0.103, "mte_psi_rad": 0.042, "mci_t_n": 859.486,
               "mci_delta_rad": 0.067, "ct_s": 1.835, "mo_kb": 78522,
               "tst_t": 163, "tst_delta": 357},
    "et-dac": {"mte_le_m": 1.782, "mte_psi_rad": 0.053, "mci_t_n": 660.690,
               "mci_delta_rad": 0.068, "ct_s": 1.265, "mo_kb": 69707,
               "tst_t": 88, "tst_delta": 322},
    "rdc": {"mte_le_m": 3.265, "mte_psi_rad": 0.245, "mci_t_n": 664.937,
            "mci_delta_rad": 0.056, "ct_s": 0.904, "mo_kb": 11258,
            "tst_t": 5000, "tst_delta": 5000},
}

TABLE_4_SUDDEN: dict[str, dict[str, Any]] = {
    "et-acc": {"mte_le_m": 0.424, "mte_psi_rad": 0.0168, "mci_t_n": 5789.33,
               "mci_delta_rad": 0.0135, "ct_s": None, "tst_t": None, "tst_delta": None},
    "rdc": {"mte_le_m": 4.019, "mte_psi_rad": 0.0849, "mci_t_n": 871.16,
            "mci_delta_rad": 0.0170, "ct_s": None, "tst_t": None, "tst_delta": None},
}

PAPER_TABLES: dict[str, tuple[str, dict[str, dict[str, Any]]]] = {
    "round": ("Table 3", TABLE_3_ROUND),
    "sudden": ("Table 4", TABLE_4_SUDDEN),
    "sudden-smooth": ("Table 4 (paper fed the step)", TABLE_4_SUDDEN),
}

ROW_LABELS = {
    "mte_le_m": "MTE-Le [m]",
    "mte_psi_rad": "MTE-psi_e [rad]",
    "mci_t_n": "MCI-T [N]",
    "mci_delta_rad": "MCI-delta [rad]",
    "tst_t": "TST-T",
    "tst_delta": "TST-delta",
    "ct_s": "CT [s]",
    "delta_chatter_rad": "delta 1s p-p [rad]",
    "delta_max_step_rad": "delta step [rad]",
}


def paper_values(scenario: str) -> tuple[str, dict[str, dict[str, Any]]] | None:
    """(table name, controller -> values) for a scenario the paper reports."""
    return PAPER_TABLES.get(scenario)
