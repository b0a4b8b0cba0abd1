# The contrast to continuous_switching.yaml (PHYSICS.md section 7: "Ramping a pattern that
# opposes the up state first, inside the bistable region, snaps"). Both start up and end down at
# zero amplitude. continuous_switching.yaml goes around the critical point (binary mode 1 first,
# to 27.4 sqrt(eps)) and gets there without a snap; this route ramps the binarised mode-0 pattern
# that opposes the up state straight away, so it stays inside the bistable region and snaps
# (shallow theory: at 20.38 sqrt(eps) = 2.233/L, through the antisymmetric mode). The pattern
# keeps the arch down on the way back to zero. (Returning along the binary mode-1 axis instead
# would pass the critical point itself, a pitchfork whose side the rig's ripple decides:
# docs/loop.md, "Chatter at a critical point".)
protocol: continuous-switching-inside
description: "Binary mode-0 ramp inside the bistable region: snaps down, stays down"
bc: clamped
eps: 0.012
profiles:
  - {name: binary-mode0}
program:
  - {hold: 5}
  - {ramp_to: 3.0, rate: 0.02}
  - {hold: 10}
  - {ramp_to: 0.0, rate: 0.02}
  - {hold: 5}
limits: {max_temp_c: 85}
# the same controller as continuous_switching.yaml
control: {controller: bang-bang, hysteresis_k: 0.2, power: 0.4, hold_mode0: true}
