# Complete, valid gearbox config for tests (fake plugins registered by the test).
rig: gearbox
dbc: ../../../dbc/gearbox.dbc
bus:
  interface: virtual
  channel: test
  bitrate: 1000000
  busload_limit: 0.7
  receive_own_messages: false
  can_filters: true
loop:
  rate_hz: 1000.0
  spin_us: 50.0
frames:
  position: {message: ActuatorPosition, signal: Position, timeout_periods: 10}
  command: {message: ValveCommand}
  setpoint: {message: GearRequest, signal: Gear, enable_signal: Enable, timeout_periods: 10}
  status: {message: RuntimeStatus}
  estimate: {message: ObserverEstimate, period_ms: 20}
  truth: {messages: [SimTruthPressure, SimTruthMotion]}
  max_delta_counter: 1
safe_state: {Solenoid1: 0, Solenoid2: 0}
observer:
  type: fake_obs
  params: {supply_pressure_bar: 9.5}
controller:
  type: fake_ctl
  params: {deadband_mm: 0.3}
plant:
  type: fake_plant
  params: {stroke_mm: 12.0}
ecu:
  command_timeout_ms: 20.0
  seed: 7
  start_position_mm: -12.0
logging:
  dir: hil-logs
  frame_format: asc
  flush_interval_s: 0.5
  signals: true
