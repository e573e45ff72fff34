"""Checking that an HDF5 table read from one of the project's files has the layout its reader
expects, before reading it: damaged or foreign metadata then gives one message naming the
table and column (exit 3) instead of a failure somewhere downstream.

A layout is a dict ``column -> (dtype, shape of one row)``, as the readers declare them; the
dtype may be a variable-length string dtype (text) and the row shape None (any). A table is
either a 1-D compound dataset (one record per row) or a group with one dataset per column.
"""

from __future__ import annotations

import h5py
import numpy as np

from visemecap.errors import InputError

__all__ = ["check_table"]


def _kind_matches(dtype: np.dtype, expected) -> bool:
    """Whether a stored column's dtype can hold the layout's ``expected`` dtype: text for
    text, integers for integers, floats for floats (widths may differ)."""
    if h5py.check_string_dtype(np.dtype(expected)) is not None:
        return h5py.check_string_dtype(dtype) is not None
    want = np.dtype(expected).kind
    return dtype.names is None and dtype.kind in ("iu" if want in "iu" else want)


def _shape_matches(shape: tuple, inner) -> bool:
    return inner is None or tuple(shape) == tuple(inner)


def check_table(node, columns: dict, where: str) -> None:
    """InputError (exit 3) unless ``node`` holds every column of ``columns`` with its dtype
    kind and row shape, as a compound 1-D dataset or a group of datasets; ``where`` starts
    the message (e.g. ``"s.h5: table /beats"``)."""

    def bad(what: str) -> InputError:
        return InputError(f"{where}: {what}; the file is damaged or not written by visemecap")

    if isinstance(node, h5py.Dataset):
        names = node.dtype.names
        if names is None or node.ndim != 1:
            raise bad(f"expected a table of records, found a {node.ndim}-D array of {node.dtype}")
        for col, (dtype, inner) in columns.items():
            if col not in names:
                raise bad(f"column '{col}' is missing")
            field = node.dtype.fields[col][0]
            base, shape = field.subdtype or (field, ())
            if not _kind_matches(base, dtype) or not _shape_matches(shape, inner):
                raise bad(f"column '{col}' has the wrong type ({field})")
        return
    if not isinstance(node, h5py.Group):
        raise bad("expected a table, found something else")
    for col, (dtype, inner) in columns.items():
        ds = node.get(col)
        if not isinstance(ds, h5py.Dataset):
            raise bad(f"column '{col}' is missing")
        rows_ok = ds.ndim >= 1 and (inner is None or ds.ndim == 1 + len(inner))
        if not rows_ok or not _shape_matches(ds.shape[1:], inner):
            want = "(rows, ...)" if inner is None else f"(rows{''.join(f', {n}' for n in inner)})"
            raise bad(f"column '{col}' has shape {ds.shape}, expected {want}")
        if not _kind_matches(ds.dtype, dtype):
            want = "text" if h5py.check_string_dtype(np.dtype(dtype)) else np.dtype(dtype)
            raise bad(f"column '{col}' holds {ds.dtype}, expected {want}")
