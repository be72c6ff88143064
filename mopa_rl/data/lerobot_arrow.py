"""The parquet side of the LeRobot v3.0 format (``pyarrow``, the ``lerobot`` extra): the data
files' arrow schema (with the ``datasets`` feature metadata lerobot's loader expects) and
``meta/tasks.parquet``. The folder layout itself: :mod:`mopa_rl.data.lerobot_format`.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from mopa_rl.data.lerobot_format import TASKS_PATH, LeRobotFormatError

__all__ = ["IMAGE_TYPE", "arrow_schema", "read_tasks", "tasks_table"]

_ARROW_TYPES = {
    "float32": pa.float32(),
    "float64": pa.float64(),
    "int64": pa.int64(),
    "int32": pa.int32(),
    "bool": pa.bool_(),
    "uint8": pa.uint8(),
}
#: lerobot's "image" dtype: the ``datasets.Image`` struct, PNG bytes embedded (path kept as a name).
IMAGE_TYPE = pa.struct([("bytes", pa.binary()), ("path", pa.string())])


def _arrow_type(name: str, feature: Mapping[str, Any]) -> pa.DataType:
    dtype, shape = feature["dtype"], tuple(feature["shape"])
    if dtype == "image":
        return IMAGE_TYPE
    if dtype == "string":
        return pa.string()
    if dtype not in _ARROW_TYPES:
        raise ValueError(f"feature {name!r}: dtype {dtype!r} is not supported here")
    if shape == (1,):
        return _ARROW_TYPES[dtype]
    if len(shape) == 1:
        return pa.list_(_ARROW_TYPES[dtype], shape[0])
    raise ValueError(f"feature {name!r}: shape {list(shape)} (only 1-D numeric features here)")


def _hf_feature(feature: Mapping[str, Any]) -> dict[str, Any]:
    """``datasets`` 4.x feature json, so a reader without our info.json decodes the columns."""
    dtype, shape = feature["dtype"], tuple(feature["shape"])
    if dtype == "image":
        return {"_type": "Image"}
    value = {"dtype": dtype, "_type": "Value"}
    return value if shape == (1,) else {"feature": value, "length": shape[0], "_type": "List"}


def arrow_schema(features: Mapping[str, Mapping[str, Any]]) -> pa.Schema:
    """The data files' schema: every non-video feature, in ``features`` order."""
    stored = {k: f for k, f in features.items() if f["dtype"] != "video"}
    hf = {"info": {"features": {k: _hf_feature(f) for k, f in stored.items()}}}
    fields = [pa.field(k, _arrow_type(k, f)) for k, f in stored.items()]
    return pa.schema(fields, metadata={"huggingface": json.dumps(hf)})


def tasks_table(tasks: list[str]) -> pa.Table:
    """``meta/tasks.parquet`` as pandas writes ``DataFrame({"task_index"}, index=tasks)``: the
    index column carries pandas metadata, so ``pandas.read_parquet`` (lerobot) restores it."""
    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": None},
            {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.0",
    }  # fmt: skip
    schema = pa.schema(
        [("task_index", pa.int64()), ("__index_level_0__", pa.string())],
        metadata={"pandas": json.dumps(pandas_meta)},
    )
    return pa.table(
        {"task_index": np.arange(len(tasks), dtype=np.int64), "__index_level_0__": tasks},
        schema=schema,
    )


def read_tasks(root: Path) -> dict[int, str]:
    """``task_index -> task`` from ``meta/tasks.parquet`` (index column or a ``task`` column)."""
    path = root / TASKS_PATH
    if not path.is_file():
        raise LeRobotFormatError(root, f"missing {TASKS_PATH}")
    table = pq.read_table(path)
    text = next((c for c in ("task", "__index_level_0__") if c in table.column_names), None)
    if "task_index" not in table.column_names or text is None:
        raise LeRobotFormatError(
            path,
            f"expected columns task_index and task (or a pandas index), has {table.column_names}",
        )
    return dict(zip(table["task_index"].to_pylist(), table[text].to_pylist(), strict=True))
