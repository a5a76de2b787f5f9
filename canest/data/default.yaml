# canest's packaged default configuration (`canest.config.load_config()` with no path).
#
# Every key is optional: a missing key takes the default written next to it here, which is the
# default in the code (tests/unit/test_config.py checks that this file and an empty one give
# the same configuration). The tuning sections' defaults live in canest/core/params.py, with
# their units; set only what you change. Unknown keys are errors.

bus:                      # python-can; the CLI's -i/--interface, -c/--channel, -b/--bitrate win
  interface: null         # e.g. socketcan, virtual
  channel: null           # e.g. vcan0
  bitrate: null           # bit/s

dbc:
  # path: canest.dbc      # canest's DBC (output frames); default: the packaged canest.dbc.
  #                       # Relative paths resolve against this file's folder.
  # vehicle: my-car.dbc   # the DBC of the input frames; default: the same as path
  strict: null            # vehicle DBC loading: true strict (overlapping signals are errors),
  #                       # false non-strict, null strict if it can, else non-strict + warning

estimator:
  name: ekf               # paper | paper-literal | ekf
  dt: 0.01                # s, fixed estimator step (the input frames' cycle)

# Sections mirroring canest/core/params.py field by field (defaults there):
vehicle: {}               # m, iz, lf, lr, steering_ratio
nominal: {}               # m0, iz0
sensors: {}               # simulator sensor model: *_noise, *_bias, *_lsb
paper: {}                 # the paper's ASMO + KF tuning and ERRATA switches
ekf: {}                   # the joint EKF's tuning
guards: {}                # validity guards shared by every estimator

# Where the four inputs come from (canest.frames.mapping). value_SI =
#   sign · unit · (sum or mean of the signals) / steering_ratio
inputs:
  yaw_rate:
    message: IMU_YAW_RATE
    signal: YAW_RATE
    unit: deg/s           # deg/s | rad/s
    sign: 1
    invalid_signal: YAW_RATE_QF   # non-zero = the sender flags the sample invalid
  ay:
    message: IMU_ACCEL_Y
    signal: ACCEL_Y
    unit: m/s2            # m/s2 | g
    sign: 1
    invalid_signal: ACCEL_Y_QF
  vx:
    message: VEHICLE_SPEED
    signal: SPEED
    unit: m/s             # m/s | km/h
    sign: 1
    invalid_signal: SPEED_QF
  steer:
    message: STEERING_ANGLE
    signal: STEER_WHEEL_ANGLE   # a list of signals is summed (combine: sum) or averaged (mean)
    unit: deg             # deg | rad
    sign: 1
    # steering_ratio: 16  # steering-wheel / front-wheel angle; 1 = already a front-wheel angle;
    #                     # default: vehicle.steering_ratio
    invalid_signal: STEER_WHEEL_ANGLE_QF
    # Other cars' conventions (docs/vehicles.md): sign_signal: NAME (sign-magnitude: negative
    # while NAME is non-zero); invalid_signal: [A, B] (any flag); invalid_values: [2, 3] (the
    # flag values meaning invalid; default: any non-zero); unit: mph for vx.

outputs:
  state: CANEST_STATE
  stiffness: CANEST_STIFFNESS
  status: CANEST_STATUS

timeouts:                 # s without an accepted sample before an input is stale;
  yaw_rate: null          # null = 5 × the message's GenMsgCycleTime (50 ms for 10 ms frames),
  ay: null                #        0.1 s if the DBC gives no cycle time
  vx: null
  steer: null

state:
  path: null              # file persisting the learned stiffness; null = no persistence
  interval: 60            # s between saves
