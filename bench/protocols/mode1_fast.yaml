# examples/protocols/mode1_continuous.yaml with fast ramps away from the transition (0.1/L per s)
# and 0.04/L per s from 1.6/L to 2.6/L (~75 s of experiment), for the test of its outcome
# (no snap, one continuous transition, ends up: tests/test_mode1_outcome.py).
protocol: mode1-fast
description: Mode-1 curvature ramp through the continuous transition, fast (tests)
bc: clamped
eps: 0.012
profiles:
  - {name: mode1}
program:
  - {hold: 2}
  - {ramp_to: 1.6, rate: 0.1}
  - {ramp_to: 2.6, rate: 0.04}
  - {hold: 3}
  - {ramp_to: 0.0, rate: 0.1}
  - {hold: 2}
limits: {max_temp_c: 85}
control: {controller: bang-bang, hysteresis_k: 0.2, power: 0.4, hold_mode0: true, switch_spread_k: 0.8, mode0_trim_s: 5}
