# The simulated rig: the lab's rig as a simulated world (examples/scenes/default.yaml).
# `labctl calibrate all --rig examples/rigs/sim.yaml --out DIR` calibrates it exactly as the
# real rig is calibrated (dot card, heated spots, the strip clamped at one end, loop-back
# flashes) and writes a calibration set; docs/calibration.md.
rig: sim-default
backend: sim
scene: ../scenes/default.yaml
