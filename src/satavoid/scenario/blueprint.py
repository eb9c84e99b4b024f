"""Blueprint: everything needed to replay one episode bit for bit.

Stored as Parquet (one row per episode, debris arrays as list columns) plus a manifest;
any single blueprint round-trips through JSON exactly (floats are written with repr).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import MISSING, asdict, dataclass, field, fields
from datetime import datetime
from pathlib import Path

import numpy as np

from satavoid.astro.constants import R_EARTH_M

SCHEMA_VERSION = 1

# plausibility bounds of an Earth-orbit state (positions and velocities are ECI, SI units)
MIN_ORBIT_RADIUS_M = R_EARTH_M
MAX_ORBIT_RADIUS_M = 1e9
MAX_SPEED_MPS = 20_000.0
MAX_RELATIVE_SPEED_MPS = 2 * MAX_SPEED_MPS
# the epoch as astropy's "isot" format reads it (UTC, no zone suffix), checked for real dates
EPOCH_PATTERN = re.compile(r"\d{4}-\d{2}-\d{2}T\d{2}:\d{2}:\d{2}(\.\d{1,6})?")


class BlueprintError(ValueError):
    """A blueprint that cannot be used as it is (schema version, shapes, values, capacity)."""


def _arr(x, shape_tail: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.size == 0:
        return np.zeros((0,) + shape_tail)
    return a.reshape((-1,) + shape_tail) if shape_tail else a.reshape(-1)


def _integral(bid: str, name: str, v) -> int:
    """`v` as an int; a non-integral number (1.5, nan) is an error, not truncated."""
    try:
        i = int(v)
    except (TypeError, ValueError, OverflowError):
        raise BlueprintError(f"blueprint {bid}: {name} {v!r} is not an integer") from None
    if isinstance(v, bool) or (isinstance(v, float | np.floating) and float(v) != i):
        raise BlueprintError(f"blueprint {bid}: {name} {v!r} is not an integer")
    return i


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
    def _fail(self, what: str) -> None:
        try:
            bid = self.blueprint_id
        except (TypeError, ValueError):  # a non-integer index: name it as it is
            bid = f"{self.split}-{self.index!r}"
        raise BlueprintError(f"blueprint {bid}: {what}")

    def _check_vectors(self, name: str, a: np.ndarray, lo: float, hi: float, unit: str) -> None:
        """Every row of `a` (one 3-vector or (n, 3)) finite, with lo <= |row| <= hi."""
        rows = a.reshape(-1, 3)
        with np.errstate(invalid="ignore", over="ignore"):
            norm = np.sqrt(np.einsum("ij,ij->i", rows, rows))
        ok = (norm >= lo) & (norm <= hi)  # False for nan; an inf component gives inf
        if ok.all():
            return
        bad = np.flatnonzero(~ok)
        j = int(bad[0])
        where = f"{name}[{j}]" if a.ndim == 2 else name
        value = (f"= {rows[j].tolist()}" if not np.isfinite(rows[j]).all()
                 else f"has magnitude {norm[j]:.6g} {unit}")
        self._fail(f"{where} {value}, expected a finite vector of magnitude in "
                   f"[{lo:.6g}, {hi:.6g}] {unit} ({len(bad)} of {len(rows)} bad)")

    def _check_scalars(self, name: str, a, lo: float, hi: float, unit: str,
                       lo_open: bool = False) -> None:
        """`a` (a number or an array) finite and in [lo, hi] ((lo, hi] with lo_open)."""
        if isinstance(a, np.ndarray):
            with np.errstate(invalid="ignore"):
                ok = (a <= hi) & (a < math.inf) & ((a > lo) if lo_open else (a >= lo))
            if ok.all():
                return
            j = int(np.flatnonzero(~ok)[0])
            where, value = f"{name}[{j}]", float(a[j])
        else:
            try:
                value = float(a)
            except (TypeError, ValueError):
                self._fail(f"{name} {a!r} is not a number")
            if math.isfinite(value) and value <= hi and (value > lo if lo_open else value >= lo):
                return
            where = name
        rng = ("(" if lo_open else "[") + f"{lo:.6g}, {hi:.6g}" + ("]" if hi < math.inf else ")")
        self._fail(f"{where} = {value!r} {unit}, expected a finite value in {rng} {unit}")

    def validate(self, obs_capacity: int | None = None, horizon_s: float | None = None) -> None:
        """Schema version, shapes and every numeric field finite and physically plausible.

        With `obs_capacity`, the debris must fit the observation; with `horizon_s` (the
        episode length, env.max_steps * physics.control_interval_s), every threat's TCA must
        fall inside the episode. Errors name the blueprint_id and the field."""
        if int(self.schema_version) != SCHEMA_VERSION:
            raise BlueprintError(
                f"blueprint {self.blueprint_id}: schema version {self.schema_version}, this "
                f"code reads version {SCHEMA_VERSION}; rebuild the blueprints "
                "(dvc repro build_blueprints)"
            )
        for name in ("split", "stage", "source", "epoch_utc"):
            if not isinstance(getattr(self, name), str):
                self._fail(f"{name} must be a string, got {getattr(self, name)!r}")
        for name in ("index", "seed"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 0:
                self._fail(f"{name} must be an integer >= 0, got {v!r}")
        try:
            ok = EPOCH_PATTERN.fullmatch(self.epoch_utc) and datetime.fromisoformat(self.epoch_utc)
        except ValueError:
            ok = False
        if not ok:
            self._fail(f"epoch_utc {self.epoch_utc!r} is not an ISO date-time "
                       "(YYYY-MM-DDTHH:MM:SS, UTC)")
        if self.agent_r_m.shape != (3,) or self.agent_v_mps.shape != (3,):
            self._fail(f"agent state must be 3-vectors (agent_r_m {self.agent_r_m.shape}, "
                       f"agent_v_mps {self.agent_v_mps.shape})")
        n = len(self.debris_r_m)
        if self.debris_v_mps.shape != (n, 3):
            self._fail(f"debris_r_m {self.debris_r_m.shape} and debris_v_mps "
                       f"{self.debris_v_mps.shape} must both have shape (n, 3)")
        k = len(self.threat_index)
        if not (len(self.threat_tca_s) == len(self.threat_rel_speed_mps) == k
                and self.threat_miss_m.shape == (k, 3)):
            self._fail(f"threat arrays disagree in length (threat_index {k}, threat_tca_s "
                       f"{len(self.threat_tca_s)}, threat_miss_m {self.threat_miss_m.shape}, "
                       f"threat_rel_speed_mps {len(self.threat_rel_speed_mps)})")
        if len(self.debris_norad) not in (0, n):
            self._fail(f"debris_norad has {len(self.debris_norad)} entries for {n} debris")
        if len(self.debris_norad) and self.debris_norad.min() < 0:
            self._fail("debris_norad holds a negative catalog number")

        r_lo, r_hi = MIN_ORBIT_RADIUS_M, MAX_ORBIT_RADIUS_M
        self._check_vectors("agent_r_m", self.agent_r_m, r_lo, r_hi, "m")
        self._check_vectors("agent_v_mps", self.agent_v_mps, 0.0, MAX_SPEED_MPS, "m/s")
        self._check_vectors("debris_r_m", self.debris_r_m, r_lo, r_hi, "m")
        self._check_vectors("debris_v_mps", self.debris_v_mps, 0.0, MAX_SPEED_MPS, "m/s")

        inf = math.inf
        self._check_scalars("agent_mass_kg", self.agent_mass_kg, 0.0, inf, "kg", lo_open=True)
        self._check_scalars("agent_fuel_kg", self.agent_fuel_kg, 0.0, inf, "kg", lo_open=True)
        if not self.agent_fuel_kg < self.agent_mass_kg:
            self._fail(f"agent_fuel_kg {self.agent_fuel_kg!r} must be below agent_mass_kg "
                       f"{self.agent_mass_kg!r} (need 0 < fuel < mass)")
        self._check_scalars("debris_radius_m", self.debris_radius_m, 0.0, inf, "m", lo_open=True)
        self._check_scalars("sat_radius_m", self.sat_radius_m, 0.0, inf, "m", lo_open=True)
        self._check_scalars("margin_m", self.margin_m, 0.0, inf, "m")
        self._check_scalars("slot_longitude_deg", self.slot_longitude_deg, -360.0, 360.0, "deg")

        if k and (self.threat_index.min() < 0 or self.threat_index.max() >= n):
            self._fail(f"threat_index {self.threat_index.tolist()} out of range for {n} debris")
        if len(np.unique(self.threat_index)) != k:
            self._fail(f"threat_index {self.threat_index.tolist()} repeats a debris")
        self._check_scalars("threat_tca_s", self.threat_tca_s, 0.0, inf, "s", lo_open=True)
        if horizon_s is not None and k and self.threat_tca_s.max() > horizon_s:
            j = int(np.argmax(self.threat_tca_s))
            tca = float(self.threat_tca_s[j])
            self._fail(f"threat_tca_s[{j}] = {tca!r} s is after the end of the episode at "
                       f"{float(horizon_s)!r} s (env.max_steps control steps of "
                       "physics.control_interval_s)")
        self._check_scalars("threat_rel_speed_mps", self.threat_rel_speed_mps, 0.0,
                            MAX_RELATIVE_SPEED_MPS, "m/s", lo_open=True)
        if not np.isfinite(self.threat_miss_m).all():
            j = int(np.flatnonzero(~np.isfinite(self.threat_miss_m).all(axis=1))[0])
            self._fail(f"threat_miss_m[{j}] {self.threat_miss_m[j].tolist()} is not finite")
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
        bid = rec.get("blueprint_id", "?")
        if int(rec["schema_version"]) != SCHEMA_VERSION:
            raise BlueprintError(
                f"blueprint {bid}: schema version "
                f"{rec['schema_version']}, this code reads version {SCHEMA_VERSION}; rebuild "
                "the blueprints (dvc repro build_blueprints)"
            )
        unknown = set(rec) - names - {"blueprint_id", "n_debris"}
        if unknown:
            raise BlueprintError(f"blueprint {bid}: unknown blueprint fields: {sorted(unknown)}")
        required = [f.name for f in fields(cls)
                    if f.default is MISSING and f.default_factory is MISSING]
        missing = [k for k in required if rec.get(k) is None]
        if missing:
            raise BlueprintError(f"blueprint {bid}: missing fields {missing}")
        kw = {k: rec[k] for k in names if k in rec}
        for k in ("index", "seed", "schema_version"):
            kw[k] = _integral(bid, k, kw[k])
        for k in ("agent_mass_kg", "agent_fuel_kg", "debris_radius_m", "sat_radius_m",
                  "margin_m", "slot_longitude_deg"):
            if k in kw:
                try:
                    kw[k] = float(kw[k])
                except (TypeError, ValueError):
                    raise BlueprintError(
                        f"blueprint {bid}: {k} {kw[k]!r} is not a number") from None
        bp = cls(**kw)
        # the derived columns, when present, must agree with what they are derived from
        if "blueprint_id" in rec and rec["blueprint_id"] != bp.blueprint_id:
            raise BlueprintError(f"blueprint {bp.blueprint_id}: record's blueprint_id is "
                                 f"{rec['blueprint_id']!r}, its split and index give "
                                 f"{bp.blueprint_id!r}")
        if "n_debris" in rec and rec["n_debris"] != bp.n_debris:
            raise BlueprintError(f"blueprint {bp.blueprint_id}: n_debris {rec['n_debris']!r} "
                                 f"but debris_r_m holds {bp.n_debris} debris")
        return bp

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


# the Arrow type of each column as write_parquet produces it (pa.Table.from_pylist of
# to_record()): "list:<t>" is a list column of element type t; a list column that is empty in
# every row comes out as list<null>, which is accepted as long as it holds no value
_COLUMN_TYPES = {
    "split": "string", "index": "int64", "seed": "int64", "epoch_utc": "string",
    "agent_r_m": "list:double", "agent_v_mps": "list:double",
    "agent_mass_kg": "double", "agent_fuel_kg": "double",
    "debris_r_m": "list:double", "debris_v_mps": "list:double",
    "threat_index": "list:int64", "threat_tca_s": "list:double",
    "threat_miss_m": "list:double", "threat_rel_speed_mps": "list:double",
    "debris_radius_m": "double", "sat_radius_m": "double", "margin_m": "double",
    "stage": "string", "source": "string", "slot_longitude_deg": "double",
    "debris_norad": "list:int64", "schema_version": "int64",
    "blueprint_id": "string", "n_debris": "int64",
}


def _type_name(t) -> str:
    import pyarrow as pa

    if pa.types.is_list(t):
        return f"list:{t.value_type}"
    return str(t)


def check_table_schema(table, path: str | Path) -> None:
    """The decoded table has exactly the writer's columns, types, and no nulls."""
    names = table.column_names
    if "schema_version" not in names:
        raise BlueprintError(f"{path}: no schema_version column, not a satavoid blueprint set")
    missing = [c for c in _COLUMN_TYPES if c not in names]
    extra = [c for c in names if c not in _COLUMN_TYPES]
    if missing or extra:
        raise BlueprintError(f"{path}: columns differ from the blueprint writer's (missing "
                             f"{missing}, unexpected {extra}); rebuild the blueprints "
                             "(dvc repro build_blueprints)")
    for name in names:
        col = table.column(name)
        want, found = _COLUMN_TYPES[name], _type_name(col.type)
        empty_list = (want.startswith("list:") and found == "list:null"
                      and len(col.combine_chunks().flatten()) == 0)
        if found != want and not empty_list:
            raise BlueprintError(f"{path}: column {name} has type {found}, the blueprint writer "
                                 f"writes {want}")
        if col.null_count:
            raise BlueprintError(f"{path}: column {name} holds {col.null_count} null value(s)")
        if want.startswith("list:") and not empty_list:
            inner = col.combine_chunks().flatten().null_count
            if inner:
                raise BlueprintError(f"{path}: column {name} holds {inner} null element(s)")


def read_table(path: str | Path):
    """Decode a blueprint Parquet file into an Arrow table with the writer's schema.

    A file that cannot be decoded, or whose columns or types are not the writer's, is a
    BlueprintError naming the file."""
    import pyarrow.parquet as pq

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(
            f"blueprint file {path} not found; build it with `dvc repro build_blueprints`"
        )
    try:
        table = pq.read_table(path)
    except Exception as err:  # pyarrow raises ArrowInvalid, OSError, ... on damaged files
        raise BlueprintError(f"{path}: cannot decode as Parquet ({type(err).__name__}: "
                             f"{err}); rebuild the blueprints (dvc repro build_blueprints)"
                             ) from err
    check_table_schema(table, path)
    return table


def blueprints_from_table(table, path: str | Path, limit: int | None = None,
                          **validate_kw) -> list[Blueprint]:
    """The table's first `limit` rows (all with None) as Blueprints, each validated
    (`validate_kw` as Blueprint.validate); errors are prefixed with the file."""
    if limit is not None:
        if limit < 0:
            raise ValueError(f"limit must be >= 0 (got {limit})")
        table = table.slice(0, limit)
    out = []
    for rec in table.to_pylist():
        try:
            bp = Blueprint.from_record(rec)
            if validate_kw:
                bp.validate(**validate_kw)
        except BlueprintError as err:
            raise BlueprintError(f"{path}: {err}") from None
        out.append(bp)
    return out


def read_parquet(path: str | Path, limit: int | None = None) -> list[Blueprint]:
    """The first `limit` blueprints of a Parquet file (schema-checked and validated)."""
    return blueprints_from_table(read_table(path), path, limit=limit)
