# Observer section for the gearbox rig (hil_runtime.observers.ekf:GearboxEKF).
# Units are SI (the params schema converts nothing). Control-model values are
# DELIBERATELY 10-15 % off the plant's (sim_ecu) nominal values: never estimate
# with the exact truth model (DESIGN.md §4); Q below is tuned to be robust to it.
observer:
  type: ekf                # ekf (fast, 1 kHz) | ekf_filterpy (reference) | kf (seed-000 linearized KF)
  params:
    # --- control model: geometry (docs/gearbox-model.md; same structure as the plant)
    A1: 2.4e-3             # m^2, chamber-1 piston area (plant nominal; geometry is well known)
    A2: 1.6e-3             # m^2, chamber-2 annular area
    A_c: 1.4e-3            # m^2, floating-piston area (A1 - A2 < A_c < A1)
    x_low: -0.012          # m, Low end stop (Neutral = 0)
    x_high: 0.012          # m, High end stop
    V1_dead: 17.0e-6       # m^3, plant 15 cm^3: +13 % deliberate offset (pipes/ports poorly known)
    V2_dead: 17.0e-6       # m^3, plant 15 cm^3: +13 % deliberate offset
    m_MP: 1.7              # kg, plant 1.5 kg: +13 % deliberate offset (linkage mass uncertain)
    m_FP: 0.28             # kg, plant 0.25 kg: +12 % deliberate offset
    # --- supply and ambient
    p_sup: 9.5e+5          # Pa abs, seed 000 §3.1: 9.5 bar supply; also the assumed control-chamber pressure
    T_sup: 293.15          # K, supply air temperature
    p_atm: 101325.0        # Pa abs, ambient / exhaust
    T_amb: 293.15          # K, ambient and wall temperature
    # --- valves (ISO 6358), proportional opening u: supply u*C_in, exhaust (1-u)*C_ex
    C_in: 0.88e-8          # m^3/(s Pa), plant 1.0e-8: -12 % deliberate offset
    C_ex: 1.32e-8          # m^3/(s Pa), plant 1.2e-8: +10 % deliberate offset
    b: 0.3                 # 1, critical pressure ratio (typical solenoid valve)
    # --- heat transfer and friction
    hA1: 0.34              # W/K, chamber-1 wall h*A (plant-like 0.3, +13 %: poorly known)
    hA2: 0.34              # W/K, chamber-2 wall h*A
    d_f: 170.0             # N s/m, viscous friction lumping the plant's Coulomb friction (~150 +13 %)
    v_max: 5.0             # m/s, velocity bound after updates (physical max ~3.3 m/s: 450 m/s^2 over 12 mm)
    max_substep_s: 1.0e-4  # s, explicit-Euler substep inside propagate (stable up to 5e-4; 1e-4: ~1 kPa RMS integration error)
    # --- process noise: white rate errors with correlation time tau, Q = diag(sigma^2) * tau * dt
    sigma_pdot: 1.0e+7     # Pa/s, pressure-rate model error per chamber: 10-15 % of filling rates up to ~9e7 Pa/s; 1e7 gave the lowest RMSE on a mismatched-model run
    sigma_mdot: 1.0e-3     # kg/s, mass-flow model error: ~10 % of the choked supply flow (~0.01 kg/s)
    sigma_xdot: 1.0e-3     # m/s, position-rate error (x' = v is exact; small slack for the FP/stop modes)
    sigma_acc: 60.0        # m/s^2, acceleration error: Coulomb friction (~50-100 N) lumped as viscous, on 1.5-1.75 kg
    tau_model_s: 1.0e-3    # s, correlation time of those model errors (~ the valve/flow time scale)
    # --- measurement noise: R = pos_noise_std^2 + pos_quant^2 / 12
    pos_noise_std: 2.0e-5  # m, position sensor noise (0.02 mm)
    pos_quant: 1.0e-5      # m, position sensor quantization (0.01 mm)
    # --- initial covariance after reset (chambers assumed at atmosphere)
    p0_std: 2.0e+5         # Pa, the real chambers may hold residual pressure at start
    p0_mass_corr: 0.9      # 1, p/m error correlation at reset (temperature ~ ambient)
    x0_std: 1.0e-4         # m, initial position std (reset uses the measured position)
    v0_std: 0.05           # m/s, initial velocity std (reset from rest)
