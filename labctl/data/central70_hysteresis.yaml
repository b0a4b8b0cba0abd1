# The main experiment: the hysteresis loop of a flat-clamped arch at 1.2% compression
# stimulated on its central 70%. Ramp alpha up until the arch snaps down, then down
# through negative values (heating the edges instead) until it snaps back up.
# Shallow theory: threshold alpha = +-21.52 sqrt(eps) = +-2.36/L at eps = 0.012.
protocol: central70-hysteresis
description: Central-70% top-hat hysteresis loop (snap down, then back up)
bc: clamped
eps: 0.012
profiles:
  - {name: rect, width: 0.7}
program:
  - {hold: 5}
  - {ramp_to: 3.5, rate: 0.02, until: snap-down}
  - {hold: 10}
  - {ramp_to: -3.5, rate: 0.02, until: snap-up}
  - {hold: 10}
  - {ramp_to: 0.0, rate: 0.05}
  - {hold: 5}
limits: {max_temp_c: 85, max_on_time_s: 900}
# power 0.4: lit stations get 40% of full power (4 K/s instead of 10 K/s), so the one-to-two tick
# sensing delay overshoots less; on the default scene this brings the snap-down from 2.05/L to
# 2.28/L (theory 2.36/L), because the bang-bang ripple is what seeds the asymmetric mode.
control: {controller: bang-bang, hysteresis_k: 0.2, power: 0.4}
recording: {frames: true}
