# Toyota RAV4 2017-18 (powertrain bus, opendbc's toyota_2017.dbc): `canest replay LOG
# --vehicle toyota-rav4-2018 --vehicle-dbc toyota_2017.dbc`, or `--config` this file.
#
# The DBC is not shipped with canest: give it with --vehicle-dbc PATH, or put toyota_2017.dbc in
# a folder listed in CANEST_DBC_PATH (or next to a copy of this file). See docs/vehicles.md.

dbc:
  vehicle: toyota_2017.dbc  # opendbc/dbc/generator/toyota/_toyota_2017.dbc (MIT, comma.ai)
  strict: false             # PCS_HUD has overlapping signals (a message canest does not read)

estimator:
  name: ekf
  dt: 0.012                 # s: the input frames come every 11.2 ms (~89 Hz, median); a step a
  #                         # little longer than the frame period fuses no sample twice

# openpilot's published specs for "Toyota RAV4 2017-18": 3650 lb (1656 kg) + 136 kg of payload,
# wheelbase 2.65 m, steering ratio 16.88; centre of gravity taken at half the wheelbase.
vehicle:
  m: 1792.0                 # kg, 1656 + 136
  lf: 1.325                 # m, CG to front axle (wheelbase / 2)
  lr: 1.325                 # m, CG to rear axle
  iz: 3146.0                # kg·m², estimate Iz ≈ m·lf·lr (yaw radius of gyration² = lf·lr, a
  #                         # "dynamic index" of 1, typical of passenger cars within ±20 %)
  steering_ratio: 16.88
nominal:                    # the estimator's model: the same estimates (no better is known)
  m0: 1792.0
  iz0: 3146.0

ekf:                        # the EKF's sensor noise figures are RMS per sample at 1 ms (ref_dt)
  ay_noise: 0.5             # m/s²: ACCEL_Y has 0.15 m/s² RMS per 12 ms sample (high-passed,
  #                         # this log), 0.15·√12 ≈ 0.5 at 1 ms; the default 0.05 gates most of it
  r_noise: 0.006            # rad/s: YAW_RATE 0.0018 rad/s RMS per sample (0.244 deg/s LSB)

inputs:
  yaw_rate:
    message: KINEMATICS     # 0x24, ~89 Hz; LSB 0.244 deg/s; a bias of about -0.3 deg/s
    signal: YAW_RATE
    unit: deg/s
    sign: 1                 # positive left, as the steering angle (they correlate at +0.86)
  ay:
    message: KINEMATICS
    signal: ACCEL_Y
    unit: m/s2
    sign: -1                # the DBC's ACCEL_Y is positive to the right: corr(ACCEL_Y, V·r) < 0
  vx:
    message: SPEED          # 0xB4, ~42 Hz, 0.01 km/h
    signal: SPEED
    unit: km/h
    # or the mean of the wheel speeds (0xAA, ~89 Hz):
    # message: WHEEL_SPEEDS
    # signal: [WHEEL_SPEED_FL, WHEEL_SPEED_FR, WHEEL_SPEED_RL, WHEEL_SPEED_RR]
    # combine: mean
    # invalid_signal: [WHEEL_SPEED_FL_FAULT, WHEEL_SPEED_FR_FAULT, WHEEL_SPEED_RL_FAULT,
    #                  WHEEL_SPEED_RR_FAULT]
  steer:
    message: STEER_ANGLE_SENSOR   # 0x25, ~89 Hz
    signal: [STEER_ANGLE, STEER_FRACTION]   # 1.5 deg coarse + 0.1 deg fine, summed
    unit: deg
    sign: 1                 # positive left
    steering_ratio: 16.88

integrity:                  # Toyota's byte sum in the last byte (opendbc toyota_checksum): every
  #                         # mapped message carries one (KINEMATICS and STEER_ANGLE_SENSOR too,
  #                         # though this DBC names no CHECKSUM signal there); no alive counters
  KINEMATICS: {kind: toyota}
  STEER_ANGLE_SENSOR: {kind: toyota}
  SPEED: {kind: toyota}     # its CHECKSUM signal: the last byte
  # (WHEEL_SPEEDS, if mapped instead of SPEED, carries none; a check of an unmapped message
  # is left out)

timeouts:                   # the DBC gives no cycle times: 0.1 s each by default
  vx: 0.15                  # SPEED is the slowest (24 ms, gaps up to 40 ms)
