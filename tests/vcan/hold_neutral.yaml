# The bench supervisor holding Neutral, enabled, for up to 10 minutes: keeps the daemon
# ACTIVE while the fault-injection test of the vcan tier works (the test stops it).
name: hold_neutral
steps:
  - {at_s: 0.0, request: Neutral}
end_s: 600.0
