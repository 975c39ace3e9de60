"""How unkind the built-in SITL is: a SimProfile names each departure from the ideal plant, each
settable on its own and each drawn from its own seeded stream (sim_streams), so turning one on
never shifts another's draws.

Presets (PROFILES):
  ideal      the plant as it always was: commands act in the period they answer, GPS on time
             and from the start, no wind, the World Magnetic Model's field exactly, no biases,
             rigid ground (the library default of Px4Sim.for_vehicle)
  realistic  as unkind as the real simulators measured (jMAVSim and ArduCopter SITL):
             commands act the vehicle's ``[timing] actuation_delay_periods`` (default 2) control
             periods after the state they answer (jMAVSim), GPS fixes describe the state 200 ms
             before the time they are stamped with (their send time, as jMAVSim), the first fix
             2 s after the start (jMAVSim: about 9.5 s; shorter here, so that runs wait less), a
             2 m/s wind from a seeded direction with 0.5 m/s gusts, the field 1-2 deg off the
             model, IMU and barometer biases that wander, and a compliant ground whose reaction
             the accelerometer feels (the default of ``rossgc sitl``)
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rossgc_mav.core.vehicle import Vehicle

from .contact import GroundContact
from .sensor_errors import SensorErrors
from .wind import WindSpec

__all__ = ["IDEAL", "MAG_OFFSET_RANGE_DEG", "PROFILES", "REALISTIC", "SimProfile", "sim_streams"]

MAG_OFFSET_RANGE_DEG = (1.0, 2.0)  # |offset| drawn when a profile leaves it to the seed
_STREAMS = ("plant", "sensors", "wind", "sensor_drift", "magnetic")


def sim_streams(seed: int | None) -> dict[str, np.random.Generator]:
    """One independent generator per effect, all from one seed (None: fresh entropy). The first
    two ("plant": alpha draws, "sensors": white noise) are what the SITL always drew."""
    return dict(zip(_STREAMS, (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(len(_STREAMS)))))


@dataclass(frozen=True)
class SimProfile:
    """The SITL's imperfections (module docstring).

    actuation_delay_periods : control periods between the state a command answers and the period
        it starts acting in; None: the vehicle's ``[timing] actuation_delay_periods``
    gps_delay_s : age of the state a GPS fix describes when sent [s]; stamped with the send time
    gps_first_fix_s : simulated time of the first GPS fix [s]; no HIL_GPS before it (0: from the start)
    wind : the wind (sim/wind.py); None: still air
    mag_offset_deg : the field's declination minus the model's [deg, east positive]; None: drawn,
        |offset| uniform in MAG_OFFSET_RANGE_DEG, either sign
    sensor_errors : IMU and barometer biases (sim/sensor_errors.py); None: white noise only
    ground_contact : compliant ground (sim/contact.py); None: the rigid ground of the ideal plant
    """

    name: str = "custom"
    actuation_delay_periods: int | None = 0
    gps_delay_s: float = 0.0
    gps_first_fix_s: float = 0.0
    wind: WindSpec | None = None
    mag_offset_deg: float | None = 0.0
    sensor_errors: SensorErrors | None = None
    ground_contact: GroundContact | None = None

    def __post_init__(self):
        d = self.actuation_delay_periods
        if d is not None and (isinstance(d, bool) or not isinstance(d, int) or d < 0):
            raise ValueError(f"profile: actuation_delay_periods must be an integer >= 0 or None, found {d!r}")
        if not (math.isfinite(self.gps_delay_s) and 0.0 <= self.gps_delay_s <= 1.0):
            raise ValueError(f"profile: gps_delay_s must be in [0, 1] s, found {self.gps_delay_s!r}")
        if not (math.isfinite(self.gps_first_fix_s) and 0.0 <= self.gps_first_fix_s <= 600.0):
            raise ValueError(f"profile: gps_first_fix_s must be in [0, 600] s, found {self.gps_first_fix_s!r}")
        if self.mag_offset_deg is not None and not abs(self.mag_offset_deg) <= 30.0:
            raise ValueError(f"profile: mag_offset_deg must be within +-30 deg or None, found {self.mag_offset_deg!r}")

    def actuation_delay_s(self, vehicle: Vehicle) -> float:
        """The actuation delay [s]: its periods times the vehicle's ``[timing] control_period_s``."""
        n = vehicle.actuation_delay_periods if self.actuation_delay_periods is None else self.actuation_delay_periods
        return n * vehicle.control_period_s

    def magnetic_offset_rad(self, rng: np.random.Generator) -> float:
        """The declination offset [rad] (drawn from rng when the profile leaves it to the seed)."""
        if self.mag_offset_deg is not None:
            return math.radians(self.mag_offset_deg)
        return math.radians(rng.choice((-1.0, 1.0)) * rng.uniform(*MAG_OFFSET_RANGE_DEG))


IDEAL = SimProfile("ideal")
REALISTIC = SimProfile("realistic", actuation_delay_periods=None, gps_delay_s=0.2, gps_first_fix_s=2.0,
                       wind=WindSpec(mean_m_s=2.0, gust_m_s=0.5, gust_time_s=2.0), mag_offset_deg=None,
                       sensor_errors=SensorErrors(), ground_contact=GroundContact())
PROFILES = {p.name: p for p in (IDEAL, REALISTIC)}
