"""A campaign's directory: one JSON file per finished run, the campaign's description, the table.

::

    DIR/campaign.json          the campaign as run (scenario, set, grid, vary, sample)
    DIR/runs/<run_id>.json     one row per finished run (ok or failed), written atomically
    DIR/runs/<run_id>/         summary.json of the run (only with --run-dirs), its plots (--run-plots)
    DIR/results.parquet        one row per run of the campaign, written when it completes

A run's file appears whole or not at all (written to a temporary name, then renamed), so an
interrupted campaign leaves only complete results behind and a re-run knows what is done.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

TABLE_NAME = "results.parquet"


def _json_safe(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None  # JSON has no NaN; None reads back as a missing value
    return value


class ResultStore:
    """Reads and writes the files of one campaign directory ``out_dir``."""

    def __init__(self, out_dir):
        self.out_dir = Path(out_dir)
        self.runs_dir = self.out_dir / "runs"

    @property
    def table_path(self) -> Path:
        return self.out_dir / TABLE_NAME

    def run_dir(self, run_id: str) -> Path:
        """Where a run's own files go when per-run directories are asked for."""
        return self.runs_dir / run_id

    def prepare(self, description: dict) -> None:
        """Create the directories and record the campaign's description."""
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        self._write_atomically(self.out_dir / "campaign.json", description)

    def description(self) -> dict:
        """The campaign as last run into this directory (``campaign.json``)."""
        return json.loads((self.out_dir / "campaign.json").read_text(encoding="utf-8"))

    def write(self, row: dict) -> Path:
        """Store one run's row as ``runs/<run_id>.json`` (atomically)."""
        return self._write_atomically(self.runs_dir / f"{row['run_id']}.json",
                                      {k: _json_safe(v) for k, v in row.items()})

    def rows(self) -> dict[str, dict]:
        """Every stored row by run id (files of other campaigns in the same folder included)."""
        out = {}
        if self.runs_dir.is_dir():
            for path in sorted(self.runs_dir.glob("*.json")):
                row = json.loads(path.read_text(encoding="utf-8"))
                out[row["run_id"]] = row
        return out

    def write_table(self, rows: list[dict]) -> Path:
        """``results.parquet``: ``rows`` as a table, one row per run (missing values empty)."""
        import pandas as pd

        frame = pd.DataFrame(rows)
        tmp = self.table_path.with_name(f".{TABLE_NAME}.tmp")
        frame.to_parquet(tmp, index=False)
        os.replace(tmp, self.table_path)
        return self.table_path

    def read_table(self):
        """The results table as a pandas DataFrame."""
        import pandas as pd

        if not self.table_path.is_file():
            raise FileNotFoundError(f"{self.table_path} does not exist: run the campaign into {self.out_dir} first")
        return pd.read_parquet(self.table_path)

    @staticmethod
    def _write_atomically(path: Path, data: dict) -> Path:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                json.dump(data, f, indent=1, allow_nan=False)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return path
