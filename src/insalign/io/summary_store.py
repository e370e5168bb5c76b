"""Writing the summary's statistics into a results file (``align summary --write``): the group
``stats/consistency`` (docs/results-schema.md), SI values, written atomically (copy, write, rename).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np

from insalign.core.files import atomic_write
from insalign.core.schema import CONSISTENCY_AXES
from insalign.io.dims import label_group, results_coordinates


def write_summary(path, summary: dict, n_runs: int, datasets: dict[str, np.ndarray]) -> None:
    """Store the consistency statistics in ``stats/consistency`` (only on request): the attributes
    ``n_runs``, ``which = "post"``, ``note`` (the summary's ``nees_note``) and ``summary_json``,
    and the ``datasets`` in their order (:func:`insalign.analysis.summary.consistency_datasets`).

    The file is copied to ``<name>.partial``, written there and renamed into place, so a
    failure never leaves the original half-modified.
    """
    path = Path(path)
    with atomic_write(path) as tmp:
        shutil.copyfile(path, tmp)
        with h5py.File(tmp, "r+") as f:
            if "stats" not in f:
                f.create_group("stats")
            if "consistency" in f["stats"]:
                del f["stats/consistency"]
            g = f["stats"].create_group("consistency")
            g.attrs["n_runs"] = n_runs
            g.attrs["which"] = "post"
            g.attrs["note"] = summary["nees_note"]
            g.attrs["summary_json"] = json.dumps(summary)
            for name, values in datasets.items():
                g[name] = values
            label_group(g, CONSISTENCY_AXES, results_coordinates(f))
