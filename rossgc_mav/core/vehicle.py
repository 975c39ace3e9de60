"""Vehicle description: the validated contents of ``vehicles/*.toml``.

Frames: world NWU (x north, y west, z up), body FLU; the paper's frame. Units are SI and
named in every field. A bad file raises :class:`VehicleError` naming the file and field.
"""
from __future__ import annotations

import dataclasses
import hashlib
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["Motor", "PDGains", "Vehicle", "VehicleError", "load_vehicle", "parse_vehicle"]

STATE_ORDER = ("x", "y", "z", "phi", "theta", "psi", "vx", "vy", "vz", "p", "q", "r")
N_STATE = 12
N_INPUT = 4
INTEGRATED = (0, 1, 2, 5)  # x, y, z, psi: the state errors integral action integrates (nominal_gain.Ki columns)


class VehicleError(ValueError):
    """A vehicle file is missing a field or holds an invalid value."""


@dataclass(frozen=True)
class Motor:
    """One rotor. ``angle_deg`` from body +x towards body +y (FLU); ``spin`` seen from above."""

    angle_deg: float
    spin: str  # "cw" or "ccw"
    output: int  # actuator channel index


@dataclass(frozen=True)
class PDGains:
    """Cascaded PD gains of paper Table 2 (§IV-A)."""

    Kx: float
    Ky: float
    Kz: float
    Kphi: float
    Ktheta: float
    Kpsi: float
    Kphi_dot: float
    Ktheta_dot: float
    Kpsi_dot: float


@dataclass(frozen=True)
class Vehicle:
    name: str
    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]
    gravity_m_s2: float
    arm_length_m: float
    kd_over_kt_m: float
    drag_N_s_m: tuple[float, float, float]
    motors: tuple[Motor, ...]
    min_thrust_N: float
    max_thrust_N: float
    thrust_curve: str  # "quadratic" or "linear"
    motor_time_constant_s: float
    alpha_lower: tuple[float, float, float, float]
    alpha_upper: tuple[float, float, float, float]
    alpha_model: str  # "thrust_deviation" or "total"
    pd_gains: PDGains
    # optional full 4x12 nominal gain (co-designed); when set it replaces the PD law
    nominal_gain: tuple[tuple[float, ...], ...] | None
    nominal_gain_source: str
    L0: float
    S0_half_width: tuple[float, float, float, float]  # pos m, angle rad, vel m/s, rate rad/s
    sha256: str  # of the TOML bytes the vehicle was parsed from
    source: str  # file name, for messages
    # optional [timing]: the control period [s] (default the 250 Hz sensor period) and how many of
    # them pass before a motor command acts (jMAVSim measured: 2); the realistic SITL's default delay
    control_period_s: float = 0.004
    actuation_delay_periods: int = 2
    # optional [nominal_gain] Ki (4, 4): wrench per integrated [x, y, z, psi] error (LQI); None: no integrators
    integral_gain: tuple[tuple[float, ...], ...] | None = None

    @property
    def hover_thrust_N(self) -> float:
        """Per-motor thrust at hover (N)."""
        return self.mass_kg * self.gravity_m_s2 / len(self.motors)

    @property
    def inertia(self) -> np.ndarray:
        return np.asarray(self.inertia_kg_m2, dtype=float)

    @property
    def S0_box(self) -> np.ndarray:
        """(12,) half-widths of S0 in state order."""
        return np.repeat(np.asarray(self.S0_half_width, dtype=float), 3)

    def to_dict(self) -> dict:
        """All parameters, JSON-serialisable (for certificates)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "Vehicle":
        """Inverse of :meth:`to_dict` (a certificate's ``vehicle`` field)."""
        try:
            kw = dict(d)
            kw["motors"] = tuple(Motor(**m) for m in d["motors"])
            kw["pd_gains"] = PDGains(**d["pd_gains"])
            for k in ("inertia_kg_m2", "drag_N_s_m", "alpha_lower", "alpha_upper", "S0_half_width"):
                kw[k] = tuple(float(x) for x in d[k])
            for k in ("nominal_gain", "integral_gain"):
                if d.get(k) is not None:
                    kw[k] = tuple(tuple(float(x) for x in row) for row in d[k])
            return cls(**kw)
        except (KeyError, TypeError) as e:
            raise VehicleError(f"vehicle parameters incomplete or malformed: {e}") from e


def load_vehicle(path: str | Path) -> Vehicle:
    """Read and validate a vehicle TOML file."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise VehicleError(f"{path}: cannot read vehicle file: {e.strerror}") from e
    return parse_vehicle(raw, str(path))


def parse_vehicle(raw: bytes, source: str = "<vehicle>") -> Vehicle:
    try:
        doc = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise VehicleError(f"{source}: not valid TOML: {e}") from e
    r = _Reader(doc, source)
    mass = r.number("mass_properties.mass_kg", positive=True)
    inertia = r.vector("mass_properties.inertia_kg_m2", 3, positive=True)
    g = r.number("mass_properties.gravity_m_s2", positive=True)
    arm = r.number("geometry.arm_length_m", positive=True)
    kd = r.number("geometry.kd_over_kt_m", positive=True)
    drag = r.vector("geometry.drag_N_s_m", 3, nonnegative=True)
    motors = r.motors()
    tmin = r.number("motor_limits.min_thrust_N", nonnegative=True)
    tmax = r.number("motor_limits.max_thrust_N", positive=True)
    if tmax <= tmin:
        raise VehicleError(f"{source}: motor_limits.max_thrust_N ({tmax}) must exceed min_thrust_N ({tmin})")
    curve = r.choice("motor_limits.thrust_curve", ("quadratic", "linear"))
    tau = r.number("motor_limits.time_constant_s", nonnegative=True)
    if not tmin < mass * g / len(motors) < tmax:
        raise VehicleError(f"{source}: hover thrust per motor {mass * g / len(motors):.3f} N lies outside "
                           f"motor_limits [{tmin}, {tmax}] N")
    alo = r.vector("alpha.lower", 4)
    ahi = r.vector("alpha.upper", 4)
    for k in range(4):
        if alo[k] > ahi[k]:
            raise VehicleError(f"{source}: alpha.lower[{k}] = {alo[k]} exceeds alpha.upper[{k}] = {ahi[k]}")
        if alo[k] <= -1.0:
            raise VehicleError(f"{source}: alpha.lower[{k}] = {alo[k]} must be > -1 (it would remove all thrust)")
    amodel = r.choice("alpha.model", ("thrust_deviation", "total"))
    gains = PDGains(**{f: r.number(f"pd_gains.{f}", nonnegative=True) for f in PDGains.__dataclass_fields__})
    K, K_src = r.nominal_gain()
    Ki = r.integral_gain()
    L0 = r.number("search.L0", positive=True)
    s0 = r.vector("search.S0_half_width", 4, positive=True)
    period, delay = r.timing()
    name = doc.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise VehicleError(f"{source}: name must be a string")
    return Vehicle(name=name, mass_kg=mass, inertia_kg_m2=inertia, gravity_m_s2=g, arm_length_m=arm,
                   kd_over_kt_m=kd, drag_N_s_m=drag, motors=motors, min_thrust_N=tmin, max_thrust_N=tmax,
                   thrust_curve=curve, motor_time_constant_s=tau, alpha_lower=alo, alpha_upper=ahi,
                   alpha_model=amodel, pd_gains=gains, nominal_gain=K,
                   nominal_gain_source=K_src, L0=L0, S0_half_width=s0,
                   sha256=hashlib.sha256(raw).hexdigest(), source=source,
                   control_period_s=period, actuation_delay_periods=delay, integral_gain=Ki)


class _Reader:
    def __init__(self, doc: dict, source: str):
        self.doc, self.source = doc, source

    def _get(self, dotted: str):
        node = self.doc
        for part in dotted.split("."):
            if not isinstance(node, dict) or part not in node:
                raise VehicleError(f"{self.source}: missing field {dotted}")
            node = node[part]
        return node

    def _check(self, dotted: str, v, positive=False, nonnegative=False) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise VehicleError(f"{self.source}: {dotted} must be a finite number, found {v!r}")
        if positive and v <= 0:
            raise VehicleError(f"{self.source}: {dotted} must be > 0, found {v}")
        if nonnegative and v < 0:
            raise VehicleError(f"{self.source}: {dotted} must be >= 0, found {v}")
        return float(v)

    def number(self, dotted: str, **kw) -> float:
        return self._check(dotted, self._get(dotted), **kw)

    def vector(self, dotted: str, n: int, **kw) -> tuple:
        v = self._get(dotted)
        if not isinstance(v, list) or len(v) != n:
            found = f"length {len(v)}" if isinstance(v, list) else repr(v)
            raise VehicleError(f"{self.source}: {dotted} must be a list of {n} numbers, found {found}")
        return tuple(self._check(f"{dotted}[{i}]", x, **kw) for i, x in enumerate(v))

    def choice(self, dotted: str, options: tuple[str, ...]) -> str:
        v = self._get(dotted)
        if v not in options:
            raise VehicleError(f"{self.source}: {dotted} must be one of {options}, found {v!r}")
        return v

    def nominal_gain(self) -> tuple[tuple | None, str]:
        if "nominal_gain" not in self.doc:
            return None, "pd_gains (paper Table 2 structure)"
        rows = self._get("nominal_gain.K")
        if not isinstance(rows, list) or len(rows) != N_INPUT or not all(
                isinstance(x, list) and len(x) == N_STATE for x in rows):
            raise VehicleError(f"{self.source}: nominal_gain.K must be {N_INPUT} rows of {N_STATE} numbers")
        K = tuple(tuple(self._check(f"nominal_gain.K[{i}][{j}]", x) for j, x in enumerate(row))
                  for i, row in enumerate(rows))
        return K, str(self.doc["nominal_gain"].get("source", "nominal_gain.K"))

    def integral_gain(self) -> tuple | None:
        """nominal_gain.Ki: 4 rows of 4 numbers (wrench per integrated x, y, z, psi error), optional."""
        if "nominal_gain" not in self.doc or "Ki" not in self.doc["nominal_gain"]:
            return None
        rows = self._get("nominal_gain.Ki")
        if not isinstance(rows, list) or len(rows) != N_INPUT or not all(
                isinstance(x, list) and len(x) == 4 for x in rows):
            raise VehicleError(f"{self.source}: nominal_gain.Ki must be {N_INPUT} rows of 4 numbers "
                               "(wrench per integrated x, y, z, psi error)")
        return tuple(tuple(self._check(f"nominal_gain.Ki[{i}][{j}]", x) for j, x in enumerate(row))
                     for i, row in enumerate(rows))

    def timing(self) -> tuple[float, int]:
        """(timing.control_period_s [s], timing.actuation_delay_periods): the optional [timing]
        table, each field defaulting to the Vehicle dataclass default."""
        if "timing" not in self.doc:
            return Vehicle.control_period_s, Vehicle.actuation_delay_periods
        if not isinstance(self.doc["timing"], dict):
            raise VehicleError(f"{self.source}: timing must be a table")
        t = self.doc["timing"]
        period = (self.number("timing.control_period_s", positive=True) if "control_period_s" in t
                  else Vehicle.control_period_s)
        delay = t.get("actuation_delay_periods", Vehicle.actuation_delay_periods)
        if isinstance(delay, bool) or not isinstance(delay, int) or delay < 0:
            raise VehicleError(f"{self.source}: timing.actuation_delay_periods must be an integer >= 0, "
                               f"found {delay!r}")
        return period, delay

    def motors(self) -> tuple[Motor, ...]:
        ms = self._get("motors")
        if not isinstance(ms, list) or len(ms) != N_INPUT:
            raise VehicleError(f"{self.source}: motors must list {N_INPUT} [[motors]] tables")
        out = []
        for i, m in enumerate(ms):
            key = f"motors[{i}]"
            if not isinstance(m, dict):
                raise VehicleError(f"{self.source}: {key} must be a table")
            for f in ("angle_deg", "spin", "output"):
                if f not in m:
                    raise VehicleError(f"{self.source}: missing field {key}.{f}")
            ang = self._check(f"{key}.angle_deg", m["angle_deg"])
            if m["spin"] not in ("cw", "ccw"):
                raise VehicleError(f"{self.source}: {key}.spin must be 'cw' or 'ccw', found {m['spin']!r}")
            o = m["output"]
            if isinstance(o, bool) or not isinstance(o, int) or not 0 <= o < 16:
                raise VehicleError(f"{self.source}: {key}.output must be an integer in 0..15, found {o!r}")
            out.append(Motor(angle_deg=ang, spin=m["spin"], output=o))
        if len({m.output for m in out}) != len(out):
            raise VehicleError(f"{self.source}: motors[].output indices must be distinct")
        return tuple(out)
