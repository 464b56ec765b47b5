# hil-runtime: the gearbox rig (seed 000, Szabo et al., "State estimation of an
# electro-pneumatic gearbox actuator"): a heavy-truck AMT shift cylinder with a main
# piston, a floating piston and three chambers, two 3/2 solenoid valves, 9.5 bar supply,
# a position sensor only. Structure: docs/gearbox-model.md.
#
# One file for the whole rig: the daemon (hil-runtime run) reads bus/loop/frames/
# safe_state/observer/controller/logging; sim-ecu reads bus/frames/plant/ecu; SIL reads
# all of it. Every command takes --set dotted.key=value overrides.
# Units: SI unless the key says otherwise (_ms, _us, _mm); the code converts at load.
# Floats with an exponent need a dot and a signed exponent (9.5e+5, not 9.5e5): YAML 1.1
# reads 9.5e5 as a string, and the loader rejects it ("expected a number").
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
  phase_lock_us: 50.0             # us; each tick starts 50 us after the ECU's position frame arrived (the grid follows
                                  # its receive times, <= 5 us per tick): receive -> send p99 204-238 us with 20-50 us
                                  # vs 555-1110 us free-running (docs/measured.md); 50 us leaves room for arrival jitter

frames:
  # Control inputs: E2E profile 2 (CRC + alive counter), checked before use.
  position: {message: ActuatorPosition, signal: Position, timeout_periods: 10,   # 1 ms (DBC); stale after 10 ms -> SAFE
             supply_signal: SupplyPressure,  # measured supply (abs) in the same frame: the observer's model runs at it
             supply_min_kpa: 650.0,          # kPa abs (5.5 bar gauge): below it a shift cannot be trusted (truck AMTs
                                             #   typically need >= 6 bar gauge; no figure in seed 000) -> SAFE "supply low"
             supply_low_periods: 5,          # 5 frames (5 ms) in a row, so one corrupt-but-valid reading does not trip
             plausibility_limit_mm: 5.0,     # mm: measured vs estimated displacement over 50 ms, for 100 ms -> SAFE; healthy
             plausibility_window_ms: 50.0,   #   closed-loop runs (seeds 1-6) stay <= 0.6 mm at 1 kHz, <= 1.1 mm at 100 Hz,
             plausibility_persist_ms: 100.0, #   a stuck sensor / valve gives 10-250 mm; null turns it off (check warns)
             reject_limit: 10,               # 10 rejected frames in 50 periods (50 ms at 1 kHz: 20 %; a lost frame costs
             reject_window_ms: null}         #   one reject, the next one's counter skip) -> SAFE "position stream
                                             #   inconsistent": a second sender or a failing link (docs/safety.md);
                                             #   null: 50 periods, so it holds at any position period_ms
  command:  {message: ValveCommand}                                              # 1 ms (DBC): one command per control tick
  setpoint: {message: GearRequest, signal: Gear, enable_signal: Enable, timeout_periods: 10,  # 20 ms (DBC); stale after 200 ms
             reject_limit: 5, reject_window_ms: null,    # 5 rejects in 50 periods (1 s at 50 Hz: 10 %) -> SAFE
             enable_debounce_ms: 60.0,       # Enable stable at 1 for 60 ms (4 frames in a row) before activating: a
                                             #   switch bounces 1-20 ms; rejects toggling faster than ~8 Hz
             max_activations: 5,             # a 6th activation within 10 s -> SAFE, locked out for the rest of the
             activation_window_s: 10.0}      #   window: an operator (or a relay) toggling Enable makes the valves chatter
  # Monitoring (runtime -> bench) at 100 Hz: enough to watch a ~100 ms shift, cheap on the bus.
  status:   {message: RuntimeStatus}
  estimate: {message: ObserverEstimate}
  # Simulation truth (sim-ecu -> bench) at 100 Hz: recorded for validation, never fed to the controller.
  truth:    {messages: [SimTruthPressure, SimTruthMotion]}
  # each role may override the DBC cycle time with period_ms: <float>
  max_delta_counter: 1            # a lost control frame is rejected (then the counter resyncs); 1 kHz leaves no room for gaps

safe_state: {Solenoid1: 0, Solenoid2: 0}   # both chambers vented: no pressure force drives the main piston (INIT/READY/SAFE/FAULT)

# Trust over time (docs/safety.md)
safety:
  stall_limit_periods: 5          # a loop gap of > 5 periods (5 deadlines missed in a row, 5 ms) while ACTIVE -> SAFE
                                  #   "loop stalled" + observer restart; <= the 10 ms position timeout, so a stall is
                                  #   never tolerated longer than a stale position; shorter gaps: stepped over their length
  observer_settle_ms: 50.0        # activation waits until the observer has run 50 ms on fresh frames since a (re)start:
                                  #   one plausibility window, so plausibility has judged a sample before ACTIVE
  state_history: 200              # state changes kept in full (memory, report.json); all are counted per reason

ecu:
  command_timeout_ms: 20.0        # ms; sim-ecu vents both chambers after 20 missed 1 ms commands (like a real ECU's watchdog)
  seed: 1                         # RNG seed of the plant's sensor noise: same seed, same run
  start_position_mm: 0.0          # mm; start in Neutral (x = 0; Low < 0 < High)

logging:
  dir: hil-logs                   # relative to the current directory at run time
  frame_format: blf               # blf (compact, opens in CANalyzer / python-can) | asc (text)
  flush_interval_s: 1.0           # s; a stop or crash loses at most this much log
  signals: true                   # also write internal signals (estimates, commands, states) as CSV beside the frame log
  repeat_limit: 5                 # at most 5 journal lines of one kind of state change per 10 s; the rest counted in
  repeat_window_s: 10.0           #   one line (an Enable toggled at 50 Hz would write millions a day)

# Real-time process set-up of hil-runtime run and sim-ecu (hil_runtime/realtime.py), applied after start-up,
# just before the loop. Off here so the test tiers run as ordinary processes; on a bench PC set enabled: true
# (or --set realtime.enabled=true). Each setting the OS refuses is logged as one warning line with the fix,
# and the program runs on without it; report.json says what was applied ("realtime"). Measured effect:
# docs/measured.md (hil-runtime bench loop runs without and with this section).
realtime:
  enabled: false                  # true on a bench PC
  priority: 80                    # SCHED_FIFO of the daemon's loop thread (needs CAP_SYS_NICE or RLIMIT_RTPRIO >= 80,
                                  #   e.g. systemd LimitRTPRIO=80); cyclictest's customary priority; 0 = SCHED_OTHER
  ecu_priority: 79                # sim-ecu's loop, one below: on a shared core the daemon wins
  fifo_threads: true              # the frame-log writer thread at priority - 1: preempted at SCHED_OTHER while holding
                                  #   the GIL it stalled the loop (measured: docs/measured.md)
  cpus: []                        # daemon CPU affinity, e.g. [1] with isolcpus=1 on the kernel command line; [] = any
  ecu_cpus: []                    # sim-ecu CPU affinity; [] = any
  mlockall: true                  # no page of the process is paged out (needs CAP_IPC_LOCK or RLIMIT_MEMLOCK: the
                                  #   daemon locks ~0.5 GB here, sim-ecu ~0.2 GB)
  gc_freeze: true                 # gc.freeze() of the start-up heap, automatic GC off in the loop ...
  gc_threshold: 700               # ... gc.collect(0) in idle time once 700 young objects wait (CPython's own threshold)
  gc_budget_us: 300.0             # us; ... and only with >= 300 us left before the next wake-up
  timer_slack_ns: 1               # ns; prctl(PR_SET_TIMERSLACK): sleeps end on time (kernel default 50 us; RT threads
                                  #   have none anyway)
  switch_interval_us: null        # us; GIL switch interval, null = Python's 5000 us (200 us made no measurable difference)

# The control model (hil_runtime/rigs/gearbox/model.py: GearboxModelParams), declared once and
# shared by the observers and the shift controller (their params of these names come from here).
# Units are SI. Values are DELIBERATELY 10-17 % off the plant's (sim_ecu) nominal values: never
# estimate with the exact truth model (docs/architecture.md, "two models per rig"); the observer's
# Q below is tuned to be robust to it. It includes the control chamber as an air spring (sub-model:
# Vc_dead, C_feed, b_feed, hA_c).
model:
  # --- control model: geometry (docs/gearbox-model.md; same structure as the plant)
  A1: 2.4e-3             # m^2, chamber-1 piston area (plant nominal; geometry is well known)
  A2: 1.6e-3             # m^2, chamber-2 annular area
  A_c: 1.4e-3            # m^2, floating-piston area (A1 - A2 < A_c < A1)
  x_low: -0.012          # m, Low end stop (Neutral = 0)
  x_high: 0.012          # m, High end stop
  V1_dead: 17.0e-6       # m^3, plant 15 cm^3: +13 % deliberate offset (pipes/ports poorly known)
  V2_dead: 17.0e-6       # m^3, plant 15 cm^3: +13 % deliberate offset
  Vc_dead: 22.5e-6       # m^3, control chamber at FP = x_high; plant 20 cm^3: +12.5 % deliberate offset
                         #   (the air spring's stiffness; 17.5..22.5 cm^3 gave the same RMSE within 1 kPa)
  m_MP: 1.7              # kg, plant 1.5 kg: +13 % deliberate offset (linkage mass uncertain)
  m_FP: 0.28             # kg, plant 0.25 kg: +12 % deliberate offset
  # --- supply and ambient
  p_sup: 9.5e+5          # Pa abs, seed 000 §3.1: 9.5 bar supply; also the control chamber's rest pressure
  T_sup: 293.15          # K, supply air temperature
  p_atm: 101325.0        # Pa abs, ambient / exhaust
  T_amb: 293.15          # K, ambient and wall temperature
  # --- valves (ISO 6358), proportional opening u: supply u*C_in, exhaust (1-u)*C_ex
  C_in: 0.88e-8          # m^3/(s Pa), plant 1.0e-8: -12 % deliberate offset (the dominant error source:
                         #   with the plant's value the RMSE would be ~11/9 kPa)
  C_ex: 1.32e-8          # m^3/(s Pa), plant 1.2e-8: +10 % deliberate offset
  b: 0.3                 # 1, critical pressure ratio (typical solenoid valve)
  # --- control chamber feed: a fixed restriction to supply (seed 000 §2: an air spring, no valve)
  C_feed: 0.88e-9        # m^3/(s Pa), ~0.9 mm orifice; plant 1.0e-9: -12 % deliberate offset
                         #   (0.88e-9..1.12e-9 gave the same RMSE within 1 kPa)
  b_feed: 0.35           # 1, critical pressure ratio of that restriction (no data; plant 0.3: +17 %)
  # --- heat transfer and friction
  hA1: 0.34              # W/K, chamber-1 wall h*A (plant-like 0.3, +13 %: poorly known)
  hA2: 0.34              # W/K, chamber-2 wall h*A
  hA_c: 0.34             # W/K, control chamber wall h*A (similar surface, same +13 %)
  d_f: 170.0             # N s/m, viscous friction lumping the plant's Coulomb friction (~150 +13 %)
  v_max: 5.0             # m/s, velocity bound after updates (physical max ~3.3 m/s: 450 m/s^2 over 12 mm)
  max_substep_s: 1.0e-4  # s, explicit-Euler substep inside propagate (stable up to 5e-4; 1e-4: ~1 kPa RMS integration error)
  valve_delay_on_s: 5.0e-3   # s, solenoid dead time + half the opening ramp (datasheet class: 4 ms + 2 ms ramp)
  valve_delay_off_s: 4.0e-3  # s, de-energise dead time + half the ramp (3 ms + 2 ms)
  valve_ramp_s: 0.0          # s, opening ramp after the dead time, 0 = step (the half-ramp in the delays above;
                             #   4/3 ms + an explicit 2 ms ramp gave the same RMSE within 1 kPa)
  #     plus the flow-proportional (p, m) block of sigma_flow_rel (tuned in closed-loop SIL with
  #     tools/tune_observer.py: pdot 2e6..1e7 x flow_rel 0.7..1.5 x acc 60..150 all within 15.7..17.8 kPa)

# Observers (hil_runtime.observers): the one named by observer: runs; each entry of observers: is
# checked (hil-runtime check) and selectable with --set observer=NAME. The params here are the
# filter's tuning; the model comes from model: above.
observer: ekf
observers:
  ekf:                     # fast EKF (numba kernel), 1 kHz
    params: &ekf_tuning
      # --- process noise: white rate errors with correlation time tau, Q = diag(sigma^2) * tau * dt
      sigma_pdot: 5.0e+6     # Pa/s, pressure-rate model error per chamber not tied to the valve flow (work term,
                             #   volume errors, unmodelled valve dynamics); the flow errors are in sigma_flow_rel
      sigma_mdot: 1.0e-3     # kg/s, mass-flow model error: ~10 % of the choked supply flow (~0.01 kg/s)
      sigma_flow_rel: 0.5    # 1, valve-flow error relative to the modelled flow (10-15 % conductance errors,
                             #   scaled up because a conductance error is a bias, not white: ~sqrt(fill time / tau));
                             #   1.0 before issue 4: 0.5 with sigma_acc 150 puts force errors into the acceleration
                             #   rather than into p2 (robustness sweep N->H ch2 26 -> 8 kPa; closed-loop SIL
                             #   16.4/16.5 -> 17.3/18.2 kPa)
      sigma_xdot: 1.0e-3     # m/s, position-rate error (x' = v is exact; small slack for the FP/stop modes)
      sigma_acc: 150.0       # m/s^2, acceleration error: Coulomb friction (~50-100 N) lumped as viscous, on 1.5-1.75 kg,
                             #   plus the air-spring / FP force errors (60 before issue 4; 120..200 x flow_rel 0.4..0.7
                             #   all leave 1 failing single-group cell of the +-10 % sweep)
      tau_model_s: 1.0e-3    # s, correlation time of those model errors (~ the valve/flow time scale)
      # --- measurement noise: R = pos_noise_std^2 + pos_quant^2 / 12
      pos_noise_std: 2.0e-5  # m, position sensor noise (0.02 mm)
      pos_quant: 1.0e-5      # m, position sensor quantization (0.01 mm)
      pos_delay_s: 0.0       # s, measurement age in H = [0 0 0 0 1 -tau]; 0: compensating the sensor's ~0.5 ms
                             #   removed the position lag but raised the ch1 RMSE by 4-10 kPa in closed loop
      # --- initial covariance after reset (chambers assumed at atmosphere)
      p0_std: 2.0e+5         # Pa, the real chambers may hold residual pressure at start
      p0_mass_corr: 0.9      # 1, p/m error correlation at reset (temperature ~ ambient)
      x0_std: 1.0e-4         # m, initial position std (reset uses the measured position)
      v0_std: 0.05           # m/s, initial velocity std (reset from rest)
      #     chamber is unobservable and the model's vent/fill error grows unseen; at the release the
      #     switched chamber's pressure std is raised to release_p_std. Issue 4: takes the last failing
      #     +-10 % cell (C_ex -10 %, N->H ch2) from 24.8 to 16.6 kPa; 1e5 left it at 20.6, 2e5 passes too but
      #     closed-loop SIL is 18.0 / 19.4 vs 17.4 / 18.3 kPa at 3e5 (docs/observer-study.md)
      # --- release from a stop / the detent (EKFs): while the piston is held, a filling or venting
      release_p_std: 3.0e+5      # Pa, pressure std floor of a switched chamber at the release
      release_window_s: 0.05     # s, "switched": its valve command changed within 50 ms (~ a fill / vent time)
      release_sigmas: 5.0        # 1, released when a sample is 5 measurement sigmas (sqrt R: 0.1 mm here) from the hold point
      release_hold_samples: 10   # samples near a hold point before the piston counts as held there
      #     the same source and results (docs/observer-study.md; benchmarks/bench_ekf.py for the speed)
      # --- step kernel: numba-compiled when installed (pip install 'hil-runtime[jit]'), else pure Python;
      jit: auto                  # auto | numba (fail without it) | python
      #     state was tried for issue 4 and removed: it absorbed the C_in/C_ex fill-rate errors (N->L / N->H
      #     went from 7-8 to 180-190 kPa, docs/observer-study.md)
      # --- measured supply pressure (frames.position.supply_signal): the model runs at it. A p_sup filter
      supply_tau_s: 0.02     # s, low-pass on the readings: 1 kPa sensor noise -> ~0.2 kPa; a supply drop takes >= 100 ms
      supply_update_pa: 2.0e+3  # Pa, the model's p_sup follows the filtered reading when 2 kPa (0.2 %) apart
  ekf_filterpy:            # the reference EKF (filterpy), same model and tuning: slower
    params: *ekf_tuning
  kf:                      # seed 000's linearized KF, same tuning (fails N->L at 1 ms, as the seed shows; its
    params: *ekf_tuning    #   velocity drifts at rest: the plausibility check sends a closed loop on it SAFE)
  ukf:                     # unscented KF on the same model and tuning
    params: *ekf_tuning
  vel_ekf:                 # EKF aided by a velocity from the position, same tuning
    params: *ekf_tuning

# Controllers (hil_runtime.controllers): the one named by controller: runs; each entry of controllers:
# is checked and selectable with --set controller=NAME. The shift controller's force balance uses the
# control model above (model:); the gear positions are the model's end stops and Neutral = 0.
controller: gearbox_shift
controllers:
  gearbox_shift:             # on/off valve logic on the EKF's pressure and velocity estimates (seed 000's future work)
    params:
      hold_window_m: 4.0e-4    # m, a move ends (hold pattern) inside +-0.4 mm (acceptance tolerance is 0.5 mm)
      hold_speed_m_s: 0.05     # m/s, ... below this speed; also the speed a Neutral approach brakes down to
      release_window_m: 1.0e-3 # m, a held piston is driven again only outside +-1 mm (estimate noise is ~0.02 mm)
      start_speed_m_s: 0.05    # m/s, stall detection: slower than this outside the release window
      stall_retry_s: 0.02      # s, ... for 20 ms: drive again (e.g. stopped short by friction)
      brake_decel_m_s2: 150.0  # m/s^2, mean deceleration once a brake pattern acts: the patterns give 250-600 m/s^2
                               #   at full pressure (docs/gearbox-model.md statics), less while the pressure builds
      end_approach_speed_m_s: 0.15  # m/s, allowed speed at an end stop: impact energy ~17 mJ on 1.5 kg (no slamming)
      valve_dead_time_s: 4.0e-3     # s, solenoid dead time on energise (valve datasheet class; plant: 4 ms)
  constant:                  # open loop: both valves as set (valve tests, bring-up)
    params: {Solenoid1: 0.0, Solenoid2: 0.0}

plant:
  type: gearbox
  params:
    # --- geometry
    x_low: -0.012              # m; Low end stop, docs/gearbox-model.md default -12 mm
    x_high: 0.012              # m; High end stop (and FP upper limit), default +12 mm
    area_1: 2.4e-3             # m^2; MP area, chamber 1 (pushes +x), ~55 mm bore
    area_2: 1.6e-3             # m^2; MP annulus, chamber 2 (pushes -x); must be < area_1
    area_c: 1.4e-3             # m^2; FP area in the control chamber; A1-A2 < A_c < A1 gives the Neutral detent
    mass_mp: 1.5               # kg; MP + rod + shift rail + fork, reflected to the piston
    mass_fp: 0.25              # kg; floating piston (light ring piston)
    v1_dead: 15.0e-6           # m^3; chamber 1 dead volume at x_low (ports, valve line), 15 cm^3
    v2_dead: 15.0e-6           # m^3; chamber 2 dead volume at x_high, 15 cm^3
    vc_dead: 20.0e-6           # m^3; control chamber dead volume at x_fp = x_high, 20 cm^3
    # --- air supply and ambient
    p_sup: 950000.0            # Pa absolute; supply, seed 000 §3.1 (9.5 bar bench)
    t_sup: 293.15              # K; supply air 20 C (= ambient, so rest is an exact equilibrium)
    p_atm: 101325.0            # Pa absolute; exhaust/ambient, standard atmosphere
    t_amb: 293.15              # K; ambient = chamber wall temperature = exhaust back-flow temperature
    # --- valves (two 3/2 solenoids) and the control chamber restriction, ISO 6358
    c_in: 1.0e-8               # m^3/(s Pa); sonic conductance supply -> chamber, ~3 mm orifice
    c_ex: 1.2e-8               # m^3/(s Pa); sonic conductance chamber -> exhaust, slightly larger path
    b_valve: 0.3               # 1; critical pressure ratio of the valve paths (typical solenoid valve)
    c_feed: 1.0e-9             # m^3/(s Pa); control chamber fixed restriction to supply, ~0.9 mm orifice.
                               #   The issue's 0.5e-9 made every move into/out of High take ~170-180 ms
                               #   (the compressed air spring bleeds through it); 1e-9 gives 100-120 ms,
                               #   inside the 40-150 ms full-stroke sanity window, and still peaks ~15 bar.
    b_feed: 0.3                # 1; critical pressure ratio of that restriction (no data: same as valves)
    valve_dead_on_s: 4.0e-3    # s; solenoid dead time on energise (coil current rise, pull-in)
    valve_dead_off_s: 3.0e-3   # s; solenoid dead time on de-energise (flux decay)
    valve_ramp_s: 2.0e-3       # s; effective opening 0 -> 1 after the dead time (armature stroke); 0 = step
    # --- friction (MP: Karnopp + Stribeck + viscous; FP: Coulomb + viscous)
    mp_f_static: 60.0          # N; MP breakaway force (seals + shift linkage)
    mp_f_coulomb: 45.0         # N; MP sliding friction, must be <= mp_f_static
    mp_v_stribeck: 0.01        # m/s; Stribeck velocity (static -> Coulomb decay)
    mp_viscous: 80.0           # N s/m; MP viscous coefficient
    fp_f_coulomb: 15.0         # N; FP Coulomb friction (one seal), static = Coulomb
    fp_viscous: 20.0           # N s/m; FP viscous coefficient
    stick_velocity_m_s: 1.0e-4 # m/s; Karnopp dead band (stick while |F| <= breakaway), << per-step dv of a moving piston
    # --- wall heat transfer h*A (seed 002 eq. 3)
    ha_1: 0.3                  # W/K; chamber 1, ~30 W/(m^2 K) over ~100 cm^2
    ha_2: 0.3                  # W/K; chamber 2
    ha_c: 0.3                  # W/K; control chamber (similar surface, no data)
    # --- impacts (hybrid events, not penalty springs)
    restitution_stop: 0.3      # 1; Newton restitution at the end stops and the FP shoulder
    restitution_contact: 0.3   # 1; Newton restitution of MP-FP impacts (no data: same as stops)
    rest_velocity_m_s: 0.05    # m/s; slower impacts are fully inelastic; must exceed the dv a pressure
                               #   force adds in one step (~1000 m/s^2 x 50 us) or micro-bounces chatter
    # --- position sensor
    sensor_delay_s: 0.5e-3     # s; sensor + ADC + ECU sampling delay
    sensor_resolution_m: 1.0e-5  # m; quantisation 0.01 mm (0 = off)
    sensor_noise_m: 2.0e-5     # m; Gaussian noise sigma 0.02 mm from the plant's rng (0 = off)
    supply_sensor_noise_pa: 1.0e+3       # Pa; supply pressure sensor noise sigma (0-16 bar piezo transducer, 0.25 % FS)
    supply_sensor_resolution_pa: 5.0e+2  # Pa; its quantisation (12-bit over 0-2 MPa)
    # --- numerics
    integration_step_s: 5.0e-5 # s; fixed internal step: symplectic Euler (mechanics) + explicit Euler
                               #   (chamber mass/energy); ~0.02-0.05 mm / 0.02 bar from a 5 us reference
    # --- substep loop: numba-compiled when installed (pip install 'hil-runtime[jit]'), else pure Python;
    #     the same source and bit-identical trajectories (tests/unit/test_plant_jit.py), ~10x faster per advance
    jit: auto                  # auto | numba (fail without it) | python
