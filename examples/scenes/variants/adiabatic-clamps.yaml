# The lab's rig with insulated clamps (no heat sink at the clamps): docs/loop.md,
# "Why the simulated loop is wider than theory".
version: 1
kind: scene
name: adiabatic-clamps
material:
  clamp_conductance_w_k: 0.0
