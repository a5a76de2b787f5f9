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

# Where the four inputs come from (canest.frames.mapping); a field not given is the default
# input's (`yaw_rate: {unit: rad/s}`), unless the message is another one. value_SI =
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

outputs:                  # messages of dbc.path sent by CANEST, each of its kind (docs/faults.md)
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

checks:                   # the service's input plausibility checks (docs/faults.md); a per-input
  #                       # key maps yaw_rate, ay, vx, steer to a value (a missing one: default)
  jump:                   # spike: largest change per 10 ms; null = no spike check
    yaw_rate: 1.0         # rad/s
    ay: 15.0              # m/s²
    vx: 3.0               # m/s
    steer: 0.1            # rad (front-wheel angle)
  spike_accept: 3         # spikes in a row after which the new level is taken as real (a step)
  stuck_s:                # s with a bit-identical value before an input is stuck; null = no check
    yaw_rate: 0.5
    ay: 0.5
    vx: null              # a constant speed is normal
    steer: 1.0
  stuck_ref:              # the input that must move meanwhile (null: none)
    yaw_rate: ay
    ay: yaw_rate
    vx: null
    steer: yaw_rate
  stuck_move:             # by more than this (the reference's unit: m/s², rad/s, ...)
    yaw_rate: 0.5         # m/s² of a_y
    ay: 0.05              # rad/s of yaw rate
    vx: null
    steer: 0.05           # rad/s of yaw rate
  stuck_ref_tau: 0.1      # s, low-pass of the reference first (its noise is not a manoeuvre)
  fault_hold_s: 0.5       # s a FAULT bit outlives its cause
  recover_s: 0.5          # s of healthy inputs before v_y, r are valid again
  reset_hold_s: 0.3       # s the RESET bit stays up after an estimator reset
