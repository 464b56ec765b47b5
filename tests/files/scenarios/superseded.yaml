# A request that arrives while a shift is under way: High, then Low 15 ms later
# (before the piston has even left Neutral's window), then Neutral.
name: superseded
steps:
  - {at_s: 0.0, request: Neutral}
  - {at_s: 0.3, request: High}
  - {at_s: 0.315, request: Low}
  - {at_s: 0.7, request: Neutral}
end_s: 1.1
