# The lab's rig with 100x less conduction along the strip (no conduction skirts; the clamps then
# cool only their end cells): docs/loop.md, "Why the simulated loop is wider than theory".
version: 1
kind: scene
name: no-conduction
material:
  conductivity_w_mk: 0.002
