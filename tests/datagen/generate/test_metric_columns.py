"""The metric columns are the row schema's ``metrics`` group, each the labeller's field of
the same name and meaning (a flag stays a flag, a radian value stays radians)."""

from __future__ import annotations

import dataclasses
import typing

from datagen.dataset import summary
from datagen.dataset.schema import metric_columns, row_schema
from datagen.generate.rows import METRIC_COLUMNS
from planner.quality import TrajectoryMetrics

_PY = {"bool": bool, "float64": float}


def test_metric_columns_are_labeller_fields_of_the_same_type():
    hints = typing.get_type_hints(TrajectoryMetrics)
    assert {f.name for f in dataclasses.fields(TrajectoryMetrics)} >= set(metric_columns())
    for name in metric_columns():
        assert hints[name] is _PY[row_schema().column(name).dtype], name
    assert "joint_limit_violation_rad" in metric_columns() and row_schema().column("joint_limit_violation_rad").unit == "rad"


def test_row_builder_and_stats_read_the_schema_group():
    assert list(METRIC_COLUMNS) == metric_columns()
    assert list(summary.METRICS) == [c for c in metric_columns() if row_schema().column(c).dtype != "bool"]
