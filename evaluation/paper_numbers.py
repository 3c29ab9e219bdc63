"""The numbers Kargar & Kyrki publish in Tables I-IV (CARLA; 3 runs x 100 episodes, mean ± std), for side-by-side reports.

The numbers are data: ``paper_numbers.yaml`` beside this module. :func:`paper_tables` reads it once
and checks it (every method one of the registry's, :data:`training.methods.METHODS`; every metric
one of :data:`METRICS`; every cell a vehicle count with a [mean, std] pair), each fault a
:class:`~sumo_bev.config.ConfigError` naming the cell and the file.

``paper_tables()[(scenario, metric)][method][vehicles] = (mean, std)`` with scenario as sumo-bev
names it (``roundabout``, ``intersection5``; Table IV's 4-way test is ``intersection4``) and metric
one of ``crash_pct``, ``success_pct``, ``red_light_pct`` (Table III and Table IV's "passing traffic
light": 100 cars only).
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from sumo_bev.config import ConfigError, load_yaml

PAPER_NUMBERS = Path(__file__).with_name("paper_numbers.yaml")
METRICS = ("crash_pct", "success_pct", "red_light_pct")


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def load_paper_numbers(path=PAPER_NUMBERS) -> dict:
    """The tables of the YAML file at ``path``, checked (see the module docstring)."""
    from training.methods import METHODS

    tables: dict = {}
    for scenario, metrics in load_yaml(path).items():
        if not isinstance(metrics, dict):
            raise ConfigError(f"{path}: {scenario}: expected a mapping of metrics, got {metrics!r}")
        for metric, rows in metrics.items():
            where = f"{path}: {scenario}.{metric}"
            if metric not in METRICS:
                raise ConfigError(f"{where}: unknown metric (known: {', '.join(METRICS)})")
            if not isinstance(rows, dict):
                raise ConfigError(f"{where}: expected a mapping of methods, got {rows!r}")
            for method, cells in rows.items():
                if method not in METHODS:
                    raise ConfigError(f"{where}.{method}: unknown method (known: {', '.join(METHODS)})")
                if not isinstance(cells, dict):
                    raise ConfigError(f"{where}.{method}: expected {{vehicles: [mean, std]}}, got {cells!r}")
                for v, cell in cells.items():
                    if not (isinstance(v, int) and not isinstance(v, bool) and v >= 0 and isinstance(cell, list)
                            and len(cell) == 2 and all(_number(x) for x in cell)):
                        raise ConfigError(f"{where}.{method}.{v}: expected a vehicle count and [mean, std], "
                                          f"got {v!r}: {cell!r}")
                tables.setdefault((scenario, metric), {})[method] = {v: tuple(cell) for v, cell in cells.items()}
    return tables


def paper_row(method: str) -> str:
    """The paper's row a table row is compared with: the registry's ``Method.paper_row`` (the continuous SAC-AE and
    CURL: the paper's ``sac_ae`` and ``curl``), else the row's own name (a reference row: none of the paper's)."""
    from training.methods import METHODS

    m = METHODS.get(method)
    return (m.paper_row or m.name) if m is not None else method


@lru_cache(maxsize=1)
def paper_tables() -> dict:
    """The paper's tables (``paper_numbers.yaml``), read and checked once."""
    return load_paper_numbers()
