"""Two effect-signature tables side by side: the largest relative difference of every number, row by row.

    python scripts/compare_signatures.py BEFORE/signatures.csv AFTER/signatures.csv

For a change that must not move the FE results (``scripts/effect_signatures.py`` run on both revisions, for
example one of them from ``git worktree add``); exits 1 when the tables' rows or their text columns differ.
"""

from __future__ import annotations

import sys

import numpy as np
import pandas as pd


def main(before: str, after: str) -> int:
    a, b = pd.read_csv(before), pd.read_csv(after)
    if len(a) != len(b) or list(a.columns) != list(b.columns):
        print(f"the tables differ in shape: {a.shape} against {b.shape}")
        return 1
    status = 0
    for col in a.columns:
        if a[col].dtype.kind != "f":
            same = bool((a[col].astype(str) == b[col].astype(str)).all())
            print(f"{col:30s} {'identical' if same else 'DIFFERS'}")
            status |= not same
            continue
        x, y = a[col].to_numpy(), b[col].to_numpy()
        both = np.isfinite(x) & np.isfinite(y)
        rel = float(np.max(np.abs(x[both] - y[both]) / np.maximum(np.abs(x[both]), 1e-300))) if both.any() else 0.0
        print(f"{col:30s} largest relative difference {rel:.3g}; missing values alike: {bool((np.isnan(x) == np.isnan(y)).all())}")
    print(f"{len(a)} rows")
    return status


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit("usage: python scripts/compare_signatures.py BEFORE.csv AFTER.csv")
    raise SystemExit(main(*sys.argv[1:]))
