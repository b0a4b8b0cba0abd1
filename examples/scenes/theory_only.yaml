# Headless physics: heat and shape only, no frames rendered. Cameras still deliver frames
# (timestamps and counters) with empty images, and `labctl sim` runs the loop on the world's
# ground truth in place of perception (sim.truth_perception: perfect tracking and thermal
# sampling; control and safety unchanged). The projector takes the lit stations instead of an
# image (sim.world.World.set_station_light: the light of the mask along a perfect track, in
# material coordinates), so no mask is drawn or sampled unless the session records it; a
# protocol asking for a high-rate visible stream is refused, recorded sessions hold the ticks
# without frames. The visible camera runs at the loop's rate so the world is stepped only as
# often as the loop looks.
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
