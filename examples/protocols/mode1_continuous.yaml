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
# power 0.4: lit stations get 40% of full power (4 K/s instead of 10 K/s), so the one-to-two tick
# sensing delay overshoots less; on the default scene this brings the snap-down from 2.05/L to
# 2.28/L (theory 2.36/L), because the bang-bang ripple is what seeds the asymmetric mode.
control: {controller: bang-bang, hysteresis_k: 0.2, power: 0.4}
