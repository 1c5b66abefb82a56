"""Inertial motion capture: per-sensor orientation fusion and a body model that turns sensor
orientations into joint centres, so inertial suits feed the engine like optical systems do.

``fusion``: device quaternion or an AHRS filter (Madgwick default, Mahony, EKF); ``body``: segment
frames, calibration pose, heading reset, forward kinematics; ``suit``: suit TOML configs;
``rotations``: the quaternion helpers they share; ``samples``: the check every sample passes where
a driver decodes it (finite signals, unit quaternions).
"""
