# Continuous switching: morph a binarised mode-0 pattern into a binarised mode-1 pattern and
# on into the inverted (mirror-image in kbar) mode-0 pattern at a fixed amplitude, so the arch
# goes from up to down around the critical point without a snap.
protocol: continuous-switching
description: Binary mode-0 -> binary mode-1 -> inverted binary mode-0 at fixed amplitude
bc: clamped
eps: 0.012
profiles:
  - {name: binary-mode0}
  - {name: binary-mode1}
  - {name: binary-mode0, inverted: true}
program:
  - {hold: 5}
  - {ramp_to: 2.0, rate: 0.05}
  - {hold: 10}
  - {morph_to: 1, duration: 90}
  - {hold: 10}
  - {morph_to: 2, duration: 90}
  - {hold: 10}
  - {ramp_to: 0.0, rate: 0.05}
limits: {max_temp_c: 85}
control: {controller: bang-bang, hysteresis_k: 0.2, power: 0.4}
