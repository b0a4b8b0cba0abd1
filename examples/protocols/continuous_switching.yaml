# Continuous switching (PHYSICS.md section 7): the arch goes from up to down without a snap by
# travelling around the mechanical critical point. The binarised mode-1 pattern has no mode-0
# part; its critical point is at 14.45 sqrt(eps) = 1.583/L (eps 1.2 %). The route ramps it to
# 3.0/L (27.4 sqrt(eps); the paper's rig reached ~33 sqrt(eps)) with a small part (weight -0.1)
# of the binarised mode-0 pattern that favours the up state, so it passes the critical point on
# the up side instead of through it (along the alpha_1 axis it would be a pitchfork, where the
# rig's ripple and biases decide the side: docs/loop.md); at 3.0/L it morphs into the binarised
# mode-0 pattern that favours the down state and ramps down. The route crosses alpha_0 = 0 only
# at alpha_1 = 2.7/L, beyond the critical point, so the arch ends down with no snap.
# continuous_switching_inside.yaml is the contrast that snaps.
protocol: continuous-switching
description: Binary mode-1 ramp past the critical point, morph to the down-favouring binary mode 0, ramp down
bc: clamped
eps: 0.012
profiles:
  - {name: binary-mode1}
  - {name: binary-mode0}
program:
  - {morph_to: [1, -0.1], duration: 5}   # weights: binary mode 1, minus a tenth of binary mode 0
  - {ramp_to: 3.0, rate: 0.02}
  - {hold: 10}
  - {morph_to: 1, duration: 90}
  - {hold: 10}
  - {ramp_to: 0.0, rate: 0.02}
  - {hold: 5}
limits: {max_temp_c: 85}
# hold_mode0: the clamps' cold zones would add a down-favouring mode-0 part (docs/loop.md)
control: {controller: bang-bang, hysteresis_k: 0.2, power: 0.4, hold_mode0: true}
