# Gearbox rig (seed 000): top-level sections of configs/gearbox.yaml.
# The observer / controller / plant sections (type + params) come from their own
# snippets; this file holds everything else. Units: YAML keys say their unit when it
# is not SI (_ms, _us, _mm); the code converts at load and works in SI.
# Reference of every key: hil_runtime.config.config_reference().

rig: gearbox                      # selects nothing by itself; names logs and reports
dbc: ../dbc/gearbox.dbc           # relative to this YAML file's directory (configs/)

bus:
  interface: socketcan            # bench default: kernel SocketCAN; tests use --set bus.interface=virtual / udp_multicast
  channel: can0                   # bench interface; vcan0 in the VM tier
  bitrate: 1000000                # bit/s; a dedicated bench bus at 1 Mbit/s: two 1 kHz E2E frames (DLC 2 and 4)
                                  # plus 100 Hz monitoring need ~22 % worst case; at 250 kbit/s (J1939) ~91 %: refused
  busload_limit: 0.7              # fraction of the bitrate; worst-case stuffing, leaves headroom for error frames and retries
  receive_own_messages: false     # the daemon does not need its own commands back (the frame log records what it sends)
  can_filters: true               # kernel filters for the consumed ids: no wake-ups for other traffic at 1 kHz

loop:
  rate_hz: 1000.0                 # Hz; seed 000 Table 1: the EKF still tracks at a 1 ms sample time, the linear KF fails N->L
  spin_us: 50.0                   # us; sleep until 50 us before each deadline, then busy-wait (real-time target: p99 jitter <= 50 us, docs/measured.md)

frames:
  # Control inputs: E2E profile 2 (CRC + alive counter), checked before use.
  position: {message: ActuatorPosition, signal: Position, timeout_periods: 10,   # 1 ms (DBC); stale after 10 ms -> SAFE
             supply_signal: SupplyPressure,  # measured supply (abs) in the same frame: the observer's model runs at it
             supply_min_kpa: 650.0,          # kPa abs (5.5 bar gauge): below it a shift cannot be trusted (truck AMTs
                                             #   typically need >= 6 bar gauge; no figure in seed 000) -> SAFE "supply low"
             supply_low_periods: 5,          # 5 frames (5 ms) in a row, so one corrupt-but-valid reading does not trip
             plausibility_limit_mm: 5.0,     # mm: measured vs estimated displacement over 50 ms, for 100 ms -> SAFE; healthy
             plausibility_window_ms: 50.0,   #   closed-loop runs (seeds 1-6) stay <= 0.6 mm at 1 kHz, <= 1.1 mm at 100 Hz,
             plausibility_persist_ms: 100.0} #   a stuck sensor / valve gives 10-250 mm; null turns it off (e.g. observer kf)
  command:  {message: ValveCommand}                                              # 1 ms (DBC): one command per control tick
  setpoint: {message: GearRequest, signal: Gear, enable_signal: Enable, timeout_periods: 10}  # 20 ms (DBC); stale after 200 ms
  # Monitoring (runtime -> bench) at 100 Hz: enough to watch a ~100 ms shift, cheap on the bus.
  status:   {message: RuntimeStatus}
  estimate: {message: ObserverEstimate}
  # Simulation truth (sim-ecu -> bench) at 100 Hz: recorded for validation, never fed to the controller.
  truth:    {messages: [SimTruthPressure, SimTruthMotion]}
  # each role may override the DBC cycle time with period_ms: <float>
  max_delta_counter: 1            # a lost control frame is rejected (then the counter resyncs); 1 kHz leaves no room for gaps

safe_state: {Solenoid1: 0, Solenoid2: 0}   # both chambers vented: no pressure force drives the main piston (INIT/READY/SAFE/FAULT)

ecu:
  command_timeout_ms: 20.0        # ms; sim-ecu vents both chambers after 20 missed 1 ms commands (like a real ECU's watchdog)
  seed: 1                         # RNG seed of the plant's sensor noise: same seed, same run
  start_position_mm: 0.0          # mm; start in Neutral (x = 0; Low < 0 < High)

logging:
  dir: hil-logs                   # relative to the current directory at run time
  frame_format: blf               # blf (compact, opens in CANalyzer / python-can) | asc (text)
  flush_interval_s: 1.0           # s; a stop or crash loses at most this much log
  signals: true                   # also write internal signals (estimates, commands, states) as CSV beside the frame log
