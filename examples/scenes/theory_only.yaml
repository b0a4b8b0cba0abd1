# Headless physics: heat and shape only, no frames rendered. Cameras still deliver frames
# (timestamps and counters) with empty images; use the rig's ground truth
# (SimRig.truth(), camera.truth_for(frame)) in place of perception. Cameras run at the loop's
# rate so the world is stepped only as often as the loop looks.
version: 1
kind: scene
name: theory-only
shape:
  model: shallow
world:
  max_dt_s: 0.05
visible:
  fps: 9.0
  render: false
thermal:
  render: false
