# examples/protocols/continuous_switching_inside.yaml with ramps at 0.1/L per s and shorter
# holds (~67 s of experiment), for the tests of its outcome (snaps down, stays down).
protocol: continuous-switching-inside-fast
description: "Binary mode-0 ramp inside the bistable region, fast ramps (tests): snaps down, stays down"
bc: clamped
eps: 0.012
profiles:
  - {name: binary-mode0}
program:
  - {hold: 2}
  - {ramp_to: 3.0, rate: 0.1}
  - {hold: 3}
  - {ramp_to: 0.0, rate: 0.1}
  - {hold: 2}
limits: {max_temp_c: 85}
control: {controller: bang-bang, hysteresis_k: 0.2, power: 0.4, hold_mode0: true}
