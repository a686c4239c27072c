"""Scenario schema, presets and loading: SPEC §1–§2 with every constant fixed.

A scenario file is TOML holding only the keys it changes; everything else
comes from the default (SPEC §2 exactly) or from the preset named by `base`.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, Strict, ValidationError, model_validator

GB = 1e9  # SPEC §2: 1 GB = 10⁹ bytes


class ScenarioError(ValueError):
    """A scenario file or preset that cannot be used (the CLI exits 2)."""


def _ordered(value: tuple[float, float]) -> tuple[float, float]:
    lo, hi = value
    if lo > hi:
        raise ValueError(f"low end {lo} exceeds high end {hi}")
    return value


def _nonneg_range(value: tuple[float, float]) -> tuple[float, float]:
    if value[0] < 0:
        raise ValueError(f"must be ≥ 0, got low end {value[0]}")
    return _ordered(value)


def _pos_range(value: tuple[float, float]) -> tuple[float, float]:
    if value[0] <= 0:
        raise ValueError(f"must be > 0, got low end {value[0]}")
    return _ordered(value)


def _unit_range(value: tuple[float, float]) -> tuple[float, float]:
    if value[0] < 0 or value[1] > 1:
        raise ValueError(f"must lie in [0, 1], got {list(value)}")
    return _ordered(value)


# Scalars are strict (no "3" → 3); TOML arrays become tuples of strict floats.
Float = Annotated[float, Strict()]
Int = Annotated[int, Strict()]
Str = Annotated[str, Strict()]
Pair = tuple[Float, Float]
NonNegRange = Annotated[Pair, AfterValidator(_nonneg_range)]
PosRange = Annotated[Pair, AfterValidator(_pos_range)]
UnitRange = Annotated[Pair, AfterValidator(_unit_range)]
Pos = Annotated[float, Strict(), Field(gt=0)]
NonNeg = Annotated[float, Strict(), Field(ge=0)]


class _Section(BaseModel):
    # allow_inf_nan=False: NaN and ±inf are refused in every float, arrays included, so a
    # scenario that validates has finite geometry, rates and sizes everywhere.
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Zone(_Section):
    width_m: Annotated[float, Strict(), Field(gt=0, le=1_000_000)] = 50_000.0
    """East extent of the rescue zone (local ENU x), at most 1000 km."""
    height_m: Annotated[float, Strict(), Field(gt=0, le=1_000_000)] = 50_000.0
    """North extent of the rescue zone (local ENU y), at most 1000 km."""
    origin_lat: Annotated[float, Strict(), Field(ge=-90, le=90)] = 25.2736
    """Geodetic latitude of the zone's south-west corner (for MAVLink)."""
    origin_lon: Annotated[float, Strict(), Field(ge=-180, le=180)] = 110.2900
    """Geodetic longitude of the south-west corner."""
    origin_alt_m: Annotated[float, Strict(), Field(ge=-500, le=9000)] = 150.0
    """Altitude AMSL of the south-west corner (−500 … 9000 m: the Dead Sea to Everest)."""


class Episode(_Section):
    slots: Annotated[int, Strict(), Field(ge=1, le=1000)] = 5
    """I: slots per episode."""
    slot_s: Pos = 600.0
    """δ: slot length in seconds."""
    latency_weight: NonNeg = 0.5
    """V: latency weight of the drift-plus-penalty objective (S22)."""
    latency_mode: Literal["sum", "parallel"] = "sum"
    """S14: 'sum' (paper) or 'parallel' (deviation: UAV computes while it transmits)."""
    discount: Annotated[float, Strict(), Field(ge=0, le=1)] = 0.9
    """γ_m of the MDP (§9)."""


class Uav(_Section):
    count: Annotated[int, Strict(), Field(ge=1, le=64)] = 3
    """U: number of UAVs."""
    altitude_m: Pos = 50.0
    """H: fixed flight altitude."""
    v_max: Pos = 30.0
    """Speed limit, m/s."""
    battery_wh: Pos = 200.0
    """e_max."""
    compute_hz: Pos = 5e12
    """f_u, cycles/s."""
    tx_power_w: PosRange = (0.010, 0.100)
    """P_u, drawn per UAV per episode."""
    bandwidth_hz: PosRange = (1e9, 10e9)
    """B_w of one U2G link, drawn per UAV per episode."""
    kappa: Pos = 2.4e-36
    """κ_u effective capacitance (S17)."""
    propulsion_coeff: NonNeg = 133.3
    """w_u of S18, J·s²/m² per slot."""
    detection_j_per_m: NonNeg = 0.01
    """ϖ of S19."""
    sensing_radius_m: NonNeg = 1000.0
    """r_s of S19."""
    detection_segments: Annotated[int, Strict(), Field(ge=1, le=100)] = 10
    """m of S19."""
    energy_budget_wh: Annotated[float, Strict(), Field(gt=0)] | None = None
    """Ē_u; default e_max / I."""
    min_separation_m: NonNeg = 100.0
    """D: minimum UAV separation."""
    standoff_m: NonNeg = 100.0
    """Horizontal stand-off from the target GER where a leg ends (§3, ours)."""
    obstacle_clearance_m: NonNeg = 20.0
    """Extra horizontal clearance kept from solids taller than H (ours)."""
    start_xy: list[Pair] | None = None
    """L_u^start; default evenly spaced along the south edge."""


class Ger(_Section):
    count: Annotated[int, Strict(), Field(ge=1, le=1000)] = 75
    """J: number of ground-embedded robots (the paper's range is 75…300; the SITL's gateway
    reports every one each cycle, so thousands would starve its heartbeat)."""
    height_m: NonNeg = 0.5
    """GER antenna height."""
    compute_hz: NonNegRange = (0.0, 10e12)
    """f_j^max, drawn per GER per episode."""
    busy_level: UnitRange = (0.0, 0.3)
    """a_j while busy (idle is 1.0), drawn per slot."""
    switch_prob: Annotated[float, Strict(), Field(ge=0, le=1)] = 0.2
    """Idle↔busy switch probability per slot."""


class Airship(_Section):
    position_m: tuple[Float, Float, Float] | None = None
    """Default: zone centre at 600 m."""
    altitude_m: Pos = 600.0
    """Used when position_m is not given."""
    compute_hz: Pos = 20e12
    """f_g, shared equally by the UAVs using it in a slot."""
    bandwidth_hz: Pos = 1e9
    """B_w^A, shared equally."""


class Subareas(_Section):
    count: Annotated[int, Strict(), Field(ge=1, le=1000)] = 15
    """B: grid cells of the partition (15 → 5×3, 50 → 10×5)."""


class Obstacles(_Section):
    count: Annotated[int, Strict(), Field(ge=0, le=1000)] = 40
    """Z: risk-source solids (vertical cylinders, ours)."""
    radius_m: PosRange = (30.0, 150.0)
    """Footprint radius."""
    height_m: PosRange = (20.0, 150.0)
    """Height above ground."""


class Tasks(_Section):
    data_bytes: PosRange = (12.5 * GB, 125 * GB)
    """D_b, drawn per subarea per episode."""
    intensity_cycles_per_bit: PosRange = (200.0, 500.0)
    """C_b, drawn per subarea per episode."""
    deadline_s: Pos = 300.0
    """τ_u."""


class Channel(_Section):
    los: Literal["probabilistic", "geometric"] = "probabilistic"
    """S3: Al-Hourani probability, or 0/1 from the obstacle geometry."""
    carrier_hz: Pos = 2e9
    noise_dbm: Float = -115.0
    ref_distance_m: Pos = 1.0
    path_loss_exp_los: Pos = 2.0
    path_loss_exp_nlos: Pos = 3.0
    shadowing_db_los: NonNeg = 3.0
    shadowing_db_nlos: NonNeg = 8.0
    nakagami_los: Annotated[float, Strict(), Field(ge=0.5)] = 3.0
    nakagami_nlos: Annotated[float, Strict(), Field(ge=0.5)] = 1.0
    mean_fading: Pos = 1.0
    los_a: Pos = 9.61
    los_b: Pos = 0.16


class Scenario(_Section):
    name: Str = "default"
    description: Str = "SPEC §2 exactly"
    zone: Zone = Zone()
    episode: Episode = Episode()
    uav: Uav = Uav()
    ger: Ger = Ger()
    airship: Airship = Airship()
    subareas: Subareas = Subareas()
    obstacles: Obstacles = Obstacles()
    tasks: Tasks = Tasks()
    channel: Channel = Channel()

    @model_validator(mode="after")
    def _cross_checks(self) -> "Scenario":
        u, b = self.uav.count, self.subareas.count
        if u > b:
            raise ValueError(f"uav.count = {u}: must be ≤ subareas.count = {b} (U ≤ B)")
        if self.uav.start_xy is not None:
            if len(self.uav.start_xy) != u:
                raise ValueError(f"uav.start_xy has {len(self.uav.start_xy)} entries: must have uav.count = {u}")
            for x, y in self.uav.start_xy:
                if not (0 <= x <= self.zone.width_m and 0 <= y <= self.zone.height_m):
                    raise ValueError(f"uav.start_xy = [{x}, {y}]: must lie inside the zone")
        if self.airship.position_m is not None:
            x, y, _ = self.airship.position_m
            if not (0 <= x <= self.zone.width_m and 0 <= y <= self.zone.height_m):
                raise ValueError(f"airship.position_m = [{x}, {y}, …]: must lie inside the zone")
        return self

    # -- derived values -------------------------------------------------
    @property
    def energy_budget_wh(self) -> float:
        """Ē_u = e_max / I unless set (SPEC §2)."""
        if self.uav.energy_budget_wh is not None:
            return self.uav.energy_budget_wh
        return self.uav.battery_wh / self.episode.slots

    @property
    def airship_xyz(self) -> tuple[float, float, float]:
        if self.airship.position_m is not None:
            return self.airship.position_m
        return (self.zone.width_m / 2, self.zone.height_m / 2, self.airship.altitude_m)

    @property
    def grid(self) -> tuple[int, int]:
        """(columns, rows) of the subarea grid: the most square factorisation of B (§1)."""
        return grid_shape(self.subareas.count)

    @property
    def gers_per_subarea(self) -> list[int]:
        """GERs are stratified over the cells: J // B each, the first J % B cells one more."""
        j, b = self.ger.count, self.subareas.count
        return [j // b + (1 if k < j % b else 0) for k in range(b)]

    @property
    def k_max(self) -> int:
        """K_max of S25: the largest GER count of any subarea."""
        return max(self.gers_per_subarea)

    def digest(self) -> str:
        """Stable hash of the resolved values (checkpoints record it)."""
        blob = json.dumps(self.model_dump(mode="json"), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def to_toml(self) -> str:
        import tomli_w

        return tomli_w.dumps(_drop_none(self.model_dump(mode="json")))


def grid_shape(b: int) -> tuple[int, int]:
    """Columns × rows with cols ≥ rows, cols·rows = B, as square as possible."""
    rows = max(r for r in range(1, int(math.isqrt(b)) + 1) if b % r == 0)
    return b // rows, rows


def _drop_none(obj):
    if isinstance(obj, dict):
        return {k: _drop_none(v) for k, v in obj.items() if v is not None}
    return obj


# -- loading ----------------------------------------------------------------

PRESETS = ("default", "paper-fig9", "fig10", "large", "tiny", "tight-energy")

PRESETS += ("px4-tiny",)  # `tiny` within a PX4 quadrotor's limits (docs/px4.md)


def _deep_merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def _read_preset(name: str) -> dict:
    text = resources.files("sitl.model").joinpath(f"presets/{name}.toml").read_text()
    return tomllib.loads(text)


def _format_error(source: str, err: ValidationError, data: dict) -> str:
    first = err.errors()[0]
    raw_loc = list(first["loc"])
    # An error inside an array (a pair, a list of pairs) names the whole key.
    index = next((i for i, p in enumerate(raw_loc) if isinstance(p, int)), None)
    loc = [str(p) for p in (raw_loc if index is None else raw_loc[:index])]
    key = ".".join(loc) or "(top level)"
    value = first.get("input")
    kind = first["type"]
    if index is not None:
        value = data
        for part in loc:
            value = value.get(part) if isinstance(value, dict) else None
        element = "element" if kind != "missing" else "a [low, high] pair, element"
        return f"{source}: {key} = {json.dumps(value, default=str)}: {element} {raw_loc[index]}: {first['msg']}"
    if kind == "extra_forbidden":
        section = ".".join(loc[:-1])
        allowed = _allowed_keys(section)
        return f"{source}: unknown key '{key}' (allowed in [{section or 'top level'}]: {', '.join(allowed)})"
    msg = first["msg"]
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    if first["loc"] == () or kind == "value_error" and not loc:
        return f"{source}: {msg}"
    return f"{source}: {key} = {json.dumps(value, default=str)}: {msg}"


def _allowed_keys(section: str) -> list[str]:
    model: type[BaseModel] = Scenario
    for part in [p for p in section.split(".") if p]:
        field = model.model_fields.get(part)
        if field is None or not isinstance(field.annotation, type) or not issubclass(field.annotation, BaseModel):
            return []
        model = field.annotation
    return sorted(model.model_fields)


def from_dict(data: dict, source: str = "scenario") -> Scenario:
    """Resolve a (partial) scenario mapping over its base preset and validate it."""
    data = dict(data)
    base = data.pop("base", "default")
    if not isinstance(base, str) or base not in PRESETS:
        raise ScenarioError(f"{source}: base = {base!r}: must be one of {', '.join(PRESETS)}")
    merged = _deep_merge(_resolved_preset_dict(base), data)
    try:
        return Scenario.model_validate(merged)
    except ValidationError as err:
        raise ScenarioError(_format_error(source, err, merged)) from None


def _resolved_preset_dict(name: str) -> dict:
    raw = _read_preset(name)
    parent = raw.pop("base", None)
    if parent is None or name == "default":
        return raw
    return _deep_merge(_resolved_preset_dict(parent), raw)


def load(name_or_path: str | Path) -> Scenario:
    """A preset by name, or a TOML file by path."""
    text = str(name_or_path)
    if text in PRESETS:
        return from_dict(_resolved_preset_dict(text), source=f"preset {text}")
    path = Path(text)
    if not path.is_file():
        raise ScenarioError(f"scenario '{text}': no such file, and not a preset ({', '.join(PRESETS)})")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"{path}: not valid TOML: {err}") from None
    except UnicodeDecodeError:
        raise ScenarioError(f"{path}: not a text file") from None
    return from_dict(data, source=str(path))
