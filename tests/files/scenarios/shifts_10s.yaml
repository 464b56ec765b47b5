# Ten seconds of shifts for the multi-process real-time test (1 s per gear).
name: shifts_10s
steps:
  - {at_s: 0.0, request: Neutral}
  - {at_s: 1.0, request: High}
  - {at_s: 2.0, request: Neutral}
  - {at_s: 3.0, request: Low}
  - {at_s: 4.0, request: Neutral}
  - {at_s: 5.0, request: High}
  - {at_s: 6.0, request: Neutral}
  - {at_s: 7.0, request: Low}
  - {at_s: 8.0, request: Neutral}
end_s: 9.5
