# examples/protocols/continuous_switching.yaml with ramps at 0.1/L per s and shorter holds and
# morph (~85 s of experiment), for the tests of its outcome (no snap, ends down).
protocol: continuous-switching-fast
description: Continuous switching around the critical point, fast ramps (tests)
bc: clamped
eps: 0.012
profiles:
  - {name: binary-mode1}
  - {name: binary-mode0}
program:
  - {morph_to: [1, -0.1], duration: 2}
  - {ramp_to: 3.0, rate: 0.1}
  - {hold: 3}
  - {morph_to: 1, duration: 20}
  - {hold: 3}
  - {ramp_to: 0.0, rate: 0.1}
  - {hold: 2}
limits: {max_temp_c: 85}
control: {controller: bang-bang, hysteresis_k: 0.2, power: 0.4, hold_mode0: true}
