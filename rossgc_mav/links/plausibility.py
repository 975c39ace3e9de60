"""Plausibility limits for what a simulator link decodes: a measurement beyond them is dropped and
counted, not flown on (a consumer-grade IMU saturates well below these). Shared by every link."""

MAX_ACCEL_M_S2 = 16 * 9.81  # specific force magnitude per axis
MAX_GYRO_RAD_S = 35.0
MAX_MAG_GAUSS = 4.0
MAX_SPEED_M_S = 100.0
MAX_RANGE_M = 100e3  # from home
ALT_RANGE_M = (-1000.0, 20000.0)  # AMSL
