"""One Markdown table writer for the report's summary.md and fleet-ray-eval's summary.md.

pandas' `DataFrame.to_markdown` would need the `tabulate` package for this one function; ours is
short and formats each column as the table asks."""
from __future__ import annotations

from typing import Any, Callable, Mapping

import numpy as np
import pandas as pd

Format = str | Callable[[Any], str]


def markdown_table(df: pd.DataFrame, floatfmt: str = ".4g", formats: Mapping[str, Format] | None = None,
                   headers: Mapping[str, str] | None = None) -> str:
    """A GitHub-flavoured Markdown table of df, one line per row, numeric columns right-aligned.

    A cell is formatted by formats[column] (a format spec such as ".2f", or a function of the value)
    where given, else a float with `floatfmt` and anything else with str(). headers renames columns."""
    formats, headers = dict(formats or {}), dict(headers or {})

    def cell(col: str, v: Any) -> str:
        fmt = formats.get(col)
        if callable(fmt):
            return str(fmt(v))
        if fmt is not None:
            return format(v, fmt)
        return format(v, floatfmt) if isinstance(v, (float, np.floating)) else str(v)

    def numeric(col: str) -> bool:
        return pd.api.types.is_numeric_dtype(df[col]) and not pd.api.types.is_bool_dtype(df[col]) \
            and not callable(formats.get(col))

    cols = list(df.columns)
    head = "| " + " | ".join(str(headers.get(c, c)) for c in cols) + " |"
    rule = "|" + "|".join("---:" if numeric(c) else "---" for c in cols) + "|"
    rows = ["| " + " | ".join(cell(c, v) for c, v in zip(cols, row)) + " |" for row in df.itertuples(index=False)]
    return "\n".join([head, rule, *rows])
