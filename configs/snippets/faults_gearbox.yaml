# Fault injection for sim-ecu and SIL (sim_ecu.faults) -- merge into the ecu: section of
# configs/gearbox.yaml (or pass the same with sim-ecu --fault KIND:key=value,...).
# Every kind once, one after another, on the ECU's clock (s since start). Each fault: kind,
# start_s, duration_s (omit or null: until the end) and the keys of its kind; a key the kind
# does not take is an error. What the daemon makes of each: docs/running.md, "Fault injection".
# Comment out what you do not want; the list may be empty ([]: no fault, the default).
ecu:
  faults:
    # --- position frame stream (the frame itself is bad or missing)
    - {kind: drop, start_s: 1.0, duration_s: 0.5, every_n: 3}        # every 3rd frame lost: counted, tolerated
    - {kind: drop, start_s: 2.0, duration_s: 0.5, probability: 0.2}  # 20 % lost (fault RNG: same seed, same run)
    - {kind: delay, start_s: 3.0, duration_s: 0.5, delay_ms: 5.0}    # 5 ms late (< the 10 ms timeout: not detected)
    - {kind: duplicate, start_s: 4.0, duration_s: 0.2}               # each frame twice: repeated counter, rejected
    - {kind: corrupt_crc, start_s: 5.0, duration_s: 0.05, every_n: 4}  # CRC byte inverted on every 4th frame
    - {kind: freeze_counter, start_s: 6.0, duration_s: 0.05}         # alive counter stuck: SAFE after the timeout
    - {kind: foreign_sender, start_s: 6.5, duration_s: 0.1, value_mm: -12.0}  # a second node on the position id
                                                                     #   (own counter ahead by counter_offset: 1)
    # --- the reading (valid frames, wrong value)
    - {kind: stuck_sensor, start_s: 7.0, duration_s: 0.5}            # held at the last reading (value_mm: a given one)
    - {kind: noise_burst, start_s: 8.0, duration_s: 0.1, sigma_mm: 0.5}  # Gaussian noise on the position
    # --- the actuator
    - {kind: valve_stuck, start_s: 9.0, duration_s: 0.5, valve: Solenoid2, stuck: open}    # chamber 2 on supply
    - {kind: valve_stuck, start_s: 10.0, duration_s: 0.5, valve: Solenoid1, stuck: closed}  # chamber 1 vented
    - {kind: supply_drop, start_s: 11.0, duration_s: 1.0, target_kpa: 400.0, ramp_ms: 50.0}  # abs; ramps back after
    # --- the daemon itself (SIL only: the runner withholds the core's ticks; in real time kill -STOP it)
    - {kind: stall, start_s: 12.5, duration_ms: 200.0}               # no tick for 200 ms while frames queue
