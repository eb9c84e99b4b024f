"""Blueprint: everything needed to replay one episode bit for bit.

Stored as Parquet (one row per episode, debris arrays as list columns) plus a manifest;
any single blueprint round-trips through JSON exactly (floats are written with repr).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

SCHEMA_VERSION = 1


class BlueprintError(ValueError):
    """A blueprint that cannot be used as it is (schema version, shapes, capacity)."""


def _arr(x, shape_tail: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.size == 0:
        return np.zeros((0,) + shape_tail)
    return a.reshape((-1,) + shape_tail) if shape_tail else a.reshape(-1)


@dataclass(frozen=True, eq=False)
class Blueprint:
    split: str
    index: int
    seed: int  # split seed; episode entropy is (seed, index)
    epoch_utc: str
    agent_r_m: np.ndarray  # (3,)
    agent_v_mps: np.ndarray  # (3,)
    agent_mass_kg: float
    agent_fuel_kg: float
    debris_r_m: np.ndarray  # (n, 3)
    debris_v_mps: np.ndarray  # (n, 3)
    threat_index: np.ndarray  # (k,) int: debris on a collision course (paper's target index)
    threat_tca_s: np.ndarray  # (k,) planned time of closest approach
    threat_miss_m: np.ndarray  # (k, 3) planned miss vector at TCA (debris minus agent)
    threat_rel_speed_mps: np.ndarray  # (k,)
    debris_radius_m: float
    sat_radius_m: float
    margin_m: float
    stage: str = "eval"
    source: str = "synthetic"
    slot_longitude_deg: float = 0.0
    debris_norad: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    schema_version: int = SCHEMA_VERSION

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "agent_r_m", _arr(self.agent_r_m, ()).copy())
        set_(self, "agent_v_mps", _arr(self.agent_v_mps, ()).copy())
        set_(self, "debris_r_m", _arr(self.debris_r_m, (3,)).copy())
        set_(self, "debris_v_mps", _arr(self.debris_v_mps, (3,)).copy())
        set_(self, "threat_index", np.asarray(self.threat_index, dtype=np.int64).reshape(-1))
        set_(self, "threat_tca_s", _arr(self.threat_tca_s, ()).copy())
        set_(self, "threat_miss_m", _arr(self.threat_miss_m, (3,)).copy())
        set_(self, "threat_rel_speed_mps", _arr(self.threat_rel_speed_mps, ()).copy())
        set_(self, "debris_norad", np.asarray(self.debris_norad, dtype=np.int64).reshape(-1))
        self.validate()

    # ------------------------------------------------------------------ checks
    def validate(self, obs_capacity: int | None = None) -> None:
        if int(self.schema_version) != SCHEMA_VERSION:
            raise BlueprintError(
                f"blueprint {self.blueprint_id}: schema version {self.schema_version}, this "
                f"code reads version {SCHEMA_VERSION}; rebuild the blueprints "
                "(dvc repro build_blueprints)"
            )
        if self.agent_r_m.shape != (3,) or self.agent_v_mps.shape != (3,):
            raise BlueprintError(f"blueprint {self.blueprint_id}: agent state must be 3-vectors")
        n = len(self.debris_r_m)
        if self.debris_v_mps.shape != (n, 3):
            raise BlueprintError(f"blueprint {self.blueprint_id}: debris_r_m and debris_v_mps "
                                 "must both have shape (n, 3)")
        k = len(self.threat_index)
        if not (len(self.threat_tca_s) == len(self.threat_rel_speed_mps) == k
                and self.threat_miss_m.shape == (k, 3)):
            raise BlueprintError(f"blueprint {self.blueprint_id}: threat arrays disagree in length")
        if k and (self.threat_index.min() < 0 or self.threat_index.max() >= n):
            raise BlueprintError(f"blueprint {self.blueprint_id}: threat_index out of range")
        arrays = (self.agent_r_m, self.agent_v_mps, self.debris_r_m, self.debris_v_mps)
        if not all(np.isfinite(a).all() for a in arrays):
            raise BlueprintError(f"blueprint {self.blueprint_id}: non-finite state")
        if not (0 < self.agent_fuel_kg < self.agent_mass_kg):
            raise BlueprintError(f"blueprint {self.blueprint_id}: need 0 < fuel < mass")
        if obs_capacity is not None and n > obs_capacity:
            raise BlueprintError(
                f"blueprint {self.blueprint_id} has {n} debris but the observation holds "
                f"{obs_capacity} (env.obs_debris)"
            )

    @property
    def blueprint_id(self) -> str:
        return f"{self.split}-{self.index:05d}"

    @property
    def n_debris(self) -> int:
        return len(self.debris_r_m)

    @property
    def r_eff_m(self) -> float:
        return self.sat_radius_m + self.debris_radius_m + self.margin_m

    @property
    def collision_course(self) -> bool:
        return len(self.threat_index) > 0

    # ------------------------------------------------------------------ (de)serialise
    def to_record(self) -> dict:
        d = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, np.ndarray):
                v = v.reshape(-1).tolist()
            d[f.name] = v
        d["blueprint_id"] = self.blueprint_id
        d["n_debris"] = self.n_debris
        return d

    @classmethod
    def from_record(cls, rec: dict) -> Blueprint:
        names = {f.name for f in fields(cls)}
        if "schema_version" not in rec:
            raise BlueprintError("record has no schema_version: not a satavoid blueprint")
        if int(rec["schema_version"]) != SCHEMA_VERSION:
            raise BlueprintError(
                f"blueprint {rec.get('blueprint_id', '?')}: schema version "
                f"{rec['schema_version']}, this code reads version {SCHEMA_VERSION}; rebuild "
                "the blueprints (dvc repro build_blueprints)"
            )
        unknown = set(rec) - names - {"blueprint_id", "n_debris"}
        if unknown:
            raise BlueprintError(f"unknown blueprint fields: {sorted(unknown)}")
        kw = {k: rec[k] for k in names if k in rec}
        for k in ("index", "seed", "schema_version"):
            kw[k] = int(kw[k])
        for k in ("agent_mass_kg", "agent_fuel_kg", "debris_radius_m", "sat_radius_m",
                  "margin_m", "slot_longitude_deg"):
            if k in kw:
                kw[k] = float(kw[k])
        return cls(**kw)

    def to_json(self) -> str:
        return json.dumps(self.to_record(), indent=1)

    @classmethod
    def from_json(cls, text: str) -> Blueprint:
        return cls.from_record(json.loads(text))

    def replace(self, **changes) -> Blueprint:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d.update(changes)
        return Blueprint(**d)

    def equals(self, other: Blueprint) -> bool:
        a, b = asdict(self), asdict(other)
        for k in a:
            x, y = a[k], b[k]
            if isinstance(x, np.ndarray):
                if x.shape != np.shape(y) or not np.array_equal(x, y):
                    return False
            elif x != y:
                return False
        return True


# ---------------------------------------------------------------------- Parquet I/O
def write_parquet(blueprints: list[Blueprint], path: str | Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    table = pa.Table.from_pylist([bp.to_record() for bp in blueprints])
    tmp = path.with_suffix(path.suffix + ".tmp")
    pq.write_table(table, tmp, compression="zstd", write_statistics=False)
    tmp.replace(path)


def read_parquet(path: str | Path, limit: int | None = None) -> list[Blueprint]:
    import pyarrow.parquet as pq

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(
            f"blueprint file {path} not found; build it with `dvc repro build_blueprints`"
        )
    table = pq.read_table(path)
    if "schema_version" not in table.column_names:
        raise BlueprintError(f"{path}: no schema_version column, not a satavoid blueprint set")
    rows = table.to_pylist()
    if limit is not None:
        rows = rows[:limit]
    return [Blueprint.from_record(r) for r in rows]
