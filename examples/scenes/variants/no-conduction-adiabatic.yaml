# The lab's rig with insulated clamps and 100x less conduction along the strip: docs/loop.md,
# "Why the simulated loop is wider than theory".
version: 1
kind: scene
name: no-conduction-adiabatic
material:
  conductivity_w_mk: 0.002
  clamp_conductance_w_k: 0.0
