# A faster central-70% hysteresis loop for benchmarks (bench/loop.py --quick): the built-in
# protocol (labctl/data/central70_hysteresis.yaml) with ramps at 0.1/L per s instead of 0.02
# and 5 s holds: ~170 s of experiment, the same snaps plus a larger thermal lag.
# Shallow theory: threshold alpha = +-21.52 sqrt(eps) = +-2.36/L at eps = 0.012.
protocol: central70-fast
description: Central-70% top-hat hysteresis loop, fast ramps (benchmarks)
bc: clamped
eps: 0.012
profiles:
  - {name: rect, width: 0.7}
program:
  - {hold: 5}
  - {ramp_to: 3.5, rate: 0.1, until: snap-down}
  - {hold: 5}
  - {ramp_to: -3.5, rate: 0.1, until: snap-up}
  - {hold: 5}
  - {ramp_to: 0.0, rate: 0.05}
  - {hold: 5}
limits: {max_temp_c: 85, max_on_time_s: 900}
# Measured on the default scene (docs/loop.md): lighting at full power with independent
# per-station decisions, the switching ripple and the thermal noise put a small antisymmetric
# part into kbar that seeds the asymmetric mode, and the arch snapped at 2.06-2.11/L instead of
# 2.36/L. Mirror-paired decisions (the profile is symmetric) at 40% power snap at 2.36/L.
control: {controller: bang-bang, hysteresis_k: 0.2, power: 0.4, mirror: true}
recording: {frames: true}
