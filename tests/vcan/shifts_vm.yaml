# Gearbox shift scenario for the vcan tier in the VM (tests/vcan): N -> H -> N -> L -> N at a
# 100 Hz loop. Python in the software-emulated VM runs 12-60x slower than on the host, so
# each gear is held 2 s (a shift settles in ~0.1-0.3 s of plant time) and the enable phase
# at the start is long enough for the daemon to go READY -> ACTIVE before the first shift.
name: shifts_vm
steps:
  - {at_s: 0.0, request: Neutral}   # enable; the daemon goes ACTIVE holding Neutral
  - {at_s: 2.0, request: High}
  - {at_s: 4.0, request: Neutral}
  - {at_s: 6.0, request: Low}
  - {at_s: 8.0, request: Neutral}
end_s: 10.0
