"""Per-step telemetry, streamed to Parquet row groups (never all rows in memory).

Dataset layout: <root>/controller=<key>/part-0.parquet (hive partitioning), columns per
docs/contracts.md.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from satavoid.env.reward import COMPONENTS

COLUMNS = (
    ["episode", "blueprint_id", "step", "t_s", "r_x_m", "r_y_m", "r_z_m", "v_x_mps", "v_y_mps",
     "v_z_mps", "action_x", "action_y", "action_z", "dv_step_mps", "dv_cum_mps", "fuel_kg",
     "d_min_m", "d_min_episode_m", "projected_miss_m", "closing_speed_mps", "nearest_debris",
     "debris_x_m", "debris_y_m", "debris_z_m", "offset_r_m", "offset_t_m", "offset_n_m",
     "reward"]
    + [f"r_{c}" for c in COMPONENTS]
    + ["pc_top"]  # the top threat's Pc (satavoid.evaluation.risk_eval)
)


class TelemetryWriter:
    def __init__(self, root: str | Path, controller: str, row_group_rows: int = 200_000):
        self.dir = Path(root) / f"controller={controller}"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.path = self.dir / "part-0.parquet"
        self.row_group_rows = int(row_group_rows)
        self._buf: list[dict[str, np.ndarray]] = []
        self._rows = 0
        self._writer: pq.ParquetWriter | None = None
        self.rows_written = 0

    def add(self, cols: dict[str, np.ndarray]) -> None:
        n = len(cols["step"])
        if n == 0:
            return
        self._buf.append(cols)
        self._rows += n
        if self._rows >= self.row_group_rows:
            self.flush()

    def flush(self) -> None:
        if not self._buf:
            return
        merged = {c: np.concatenate([b[c] for b in self._buf]) for c in COLUMNS}
        table = pa.table({c: merged[c] for c in COLUMNS})
        if self._writer is None:
            self._writer = pq.ParquetWriter(self.path, table.schema, compression="zstd")
        self._writer.write_table(table, row_group_size=self.row_group_rows)
        self.rows_written += table.num_rows
        self._buf.clear()
        self._rows = 0

    def close(self) -> None:
        self.flush()
        if self._writer is not None:
            self._writer.close()
            self._writer = None
