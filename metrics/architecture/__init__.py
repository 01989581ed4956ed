"""Architecture cost (Chou et al. 2020, Table I): params, FLOPs, MAC, ops and batch latency of
every predictor network, measured in one process, beside the paper's values.

counting: the static counters (the paper's definitions); measure: cases, config, timing;
page: the markdown / CSV page; cli: `python -m metrics.architecture`.
"""

from metrics.architecture.cli import main, study_ade
from metrics.architecture.counting import (
    GraphStats,
    count_flops,
    fusion_cost,
    graph_stats,
    params_excluding_fusion,
)
from metrics.architecture.measure import (
    CASES,
    LAYOUTS,
    RATIO_DEN,
    RATIO_NUM,
    ArchCase,
    ArchRow,
    BenchConfig,
    RunLoad,
    head_form_rows,
    measure,
    ratio,
    time_models,
)
from metrics.architecture.page import (
    CPU_RATIO_TARGET,
    fusion_comparison,
    orderings,
    render_markdown,
    write_results,
)

__all__ = [
    "ArchCase",
    "CASES",
    "LAYOUTS",
    "RATIO_NUM",
    "RATIO_DEN",
    "CPU_RATIO_TARGET",
    "BenchConfig",
    "ArchRow",
    "GraphStats",
    "RunLoad",
    "params_excluding_fusion",
    "fusion_cost",
    "head_form_rows",
    "count_flops",
    "graph_stats",
    "time_models",
    "measure",
    "ratio",
    "orderings",
    "render_markdown",
    "fusion_comparison",
    "write_results",
    "study_ade",
    "main",
]
