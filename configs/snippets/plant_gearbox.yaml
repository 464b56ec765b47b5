# Gearbox truth plant (sim_ecu.plants.gearbox:GearboxPlant) -- paste into configs/gearbox.yaml.
# Every value is SI, exactly as GearboxPlantParams expects; the unit is in each comment.
# Structure/coordinates: docs/gearbox-model.md (Neutral = 0, Low < 0 < High).
# Sources: seed 000 (Szabo et al., 9.5 bar bench), the issue's plausible heavy-truck
# numbers, and the reasoning given per line. Checked (statics and dynamics, 50 us step):
# N->High 106 ms, N->Low 25 ms, Low->N 46 ms, High->N 110 ms, Low->High 122 ms,
# High->Low 67 ms to within 0.3 mm, valves simply switched (dead times included).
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
    jit: auto                  # auto | numba (fail without it) | python: the substep loop compiled by numba
                               #   (the same trajectories bit for bit, tests/unit/test_plant_jit.py)
