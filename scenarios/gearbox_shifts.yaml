# Gearbox shift sequence N -> H -> N -> L -> N, the gear changes seed 000 measured
# (N->H, H->N, N->L, L->N). 0.4 s per gear: a shift settles in well under 250 ms,
# so each step shows the whole move and the hold that follows.
name: gearbox_shifts
steps:
  - {at_s: 0.0, request: Neutral}   # activate, build up the neutral detent
  - {at_s: 0.3, request: High}
  - {at_s: 0.7, request: Neutral}
  - {at_s: 1.1, request: Low}
  - {at_s: 1.5, request: Neutral}
end_s: 1.9
