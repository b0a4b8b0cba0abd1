# Stimulation with the mode-1 curvature profile has no mode-0 part: the arch goes over
# continuously, without a snap (shallow theory: alpha = 18.84 sqrt(eps) = 2.06/L at 1.2%).
protocol: mode1-continuous
description: Mode-1 curvature ramp through the continuous (second-order) transition and back
bc: clamped
eps: 0.012
profiles:
  - {name: mode1}
program:
  - {hold: 5}
  - {ramp_to: 3.0, rate: 0.02}
  - {hold: 10}
  - {ramp_to: 0.0, rate: 0.02}
  - {hold: 5}
limits: {max_temp_c: 85}
# mode 1 is antisymmetric: no mirror pairing here. hold_mode0: the clamps' cold zones would add
# a down-favouring mode-0 part and turn the continuous transition into a fold; mode0_trim_s
# trims what the hold's model misses (the hot end's stations saturated next to the right clamp)
# on the measured content; switch_spread_k spreads the stations' switching phases, which
# halves the mode-0 ripple (docs/loop.md, "Mode 1 after the hold")
control: {controller: bang-bang, hysteresis_k: 0.2, power: 0.4, hold_mode0: true, switch_spread_k: 0.8,
          mode0_trim_s: 5}
