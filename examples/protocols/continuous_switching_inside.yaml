# The contrast to continuous_switching.yaml (PHYSICS.md section 7): the same two binarised
# patterns, but the route starts with the mode-0 pattern that opposes the up state, so it
# starts inside the bistable region on the side that snaps: the arch snaps (shallow theory: at
# 20.38 sqrt(eps) = 2.233/L, through the antisymmetric mode), then stays down while the
# pattern morphs to binary mode 1 and the amplitude returns to zero.
protocol: continuous-switching-inside
description: "Binary mode-0 ramp first, inside the bistable region: snaps down"
bc: clamped
eps: 0.012
profiles:
  - {name: binary-mode0}
  - {name: binary-mode1}
program:
  - {hold: 5}
  - {ramp_to: 3.0, rate: 0.02}
  - {hold: 10}
  - {morph_to: 1, duration: 90}
  - {hold: 10}
  - {ramp_to: 0.0, rate: 0.02}
  - {hold: 5}
limits: {max_temp_c: 85}
# the same controller as continuous_switching.yaml
control: {controller: bang-bang, hysteresis_k: 0.2, power: 0.4, hold_mode0: true}
