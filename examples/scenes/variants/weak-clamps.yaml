# The lab's rig with a 10x weaker clamp contact (0.00036 W/K instead of 0.0036): docs/loop.md,
# "Why the simulated loop is wider than theory".
version: 1
kind: scene
name: weak-clamps
material:
  clamp_conductance_w_k: 0.00036
