"""Two `gdn eval --sensor P --json` results over the same views, paired view by view.

    python docs/model/paired_eval.py A.json B.json

Per sensor row (ideal, P) and figure (all sampled, top-1, top-10), B − A: the mean of the
per-view differences ± their standard error, over the views both evaluated with the service's
sampler (the method that is not the ground truth).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

FIGURES = (("success", "all sampled"), ("top1_success", "top-1"), ("top10_success", "top-10"))


def by_view(report: dict) -> dict[tuple[str, int], dict]:
    """The sampler's rows of one sensor's report, keyed by (object, view)."""
    return {(r["object_id"], r["view"]): r for r in report["rows"] if r["method"] != "ground truth"}


def main(a_path: str, b_path: str) -> None:
    a, b = (json.loads(Path(p).read_text()) for p in (a_path, b_path))
    for sensor in a:
        ra, rb = by_view(a[sensor]), by_view(b[sensor])
        keys = sorted(set(ra) & set(rb))
        for key, name in FIGURES:
            d = np.array([rb[k][key] - ra[k][key] for k in keys], dtype=float)
            se = d.std(ddof=1) / np.sqrt(len(d))
            mean_a = np.mean([ra[k][key] for k in keys])
            mean_b = np.mean([rb[k][key] for k in keys])
            print(
                f"{sensor:6s} {name:11s} {100 * mean_a:5.1f} → {100 * mean_b:5.1f} %:"
                f" {100 * d.mean():+5.1f} ± {100 * se:.1f} ({len(d)} views)"
            )


if __name__ == "__main__":
    main(*sys.argv[1:3])
