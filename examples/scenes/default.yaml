# The lab's rig as a simulated world (PHYSICS.md section 1, HARDWARE.md). Every field below is
# the default: an empty scene file gives exactly this. Reference: docs/sim.md ("Scene files").
version: 1
kind: scene
name: lab-default
seed: 0                         # renderers' noise banks and every frame's noise

strip:
  length_mm: 40.0               # free length L between the clamps (material arc length)
  thickness_mm: 0.6             # in the plane of bending: the band the side-on cameras see
  width_mm: 3.5                 # along the cameras' line of sight
  apparent_width_mm: null       # band width seen side-on (null: the thickness)
  eps: 0.012                    # end shortening: the clamps are L (1 - eps) = 39.52 mm apart
  bc: clamped                   # clamped | pinned | mixed (clamped left, pinned right)
  initial_state: up             # up | down: the pre-buckled arch (up: y > 0 at the centre)
  imperfection_per_L: 1.0e-5    # persistent kbar delta sin(2 pi s) in every model (no exact symmetry)

material:
  kbar_curve: default           # default (sim.material) | path to a curve file | an embedded curve
  heated_depth_mm: 0.6          # layer the 1-D heat model lumps behind the lit face
  density_kg_m3: 1100.0
  specific_heat_j_kgk: 1150.0
  conductivity_w_mk: 0.2
  absorptance: 0.9              # of the projector's light
  loss_coefficient_w_m2k: 12.0  # convection + linearised radiation: cools in ~21 s
  clamp_conductance_w_k: 0.0036 # per clamp contact (nearly isothermal clamps)
  youngs_modulus_pa: 3.0e+6     # bending time T_b = 0.177 s
  zeta_air: 0.01                # damping ratios on the first mode of the straight strip
  zeta_material: 0.04

heat:
  n_cells: 200                  # 0.2 mm cells
  scheme: tr-bdf2               # tr-bdf2 | backward-euler | crank-nicolson
  ambient_c: 22.0
  clamp_temp_c: null            # null: ambient; one value or [left, right]
  initial_temp_c: null          # null: ambient

shape:
  model: auto                   # auto | shallow | nonlinear | rod; auto: shallow at this eps
  auto_tolerance: 0.01          # auto takes shallow while eps / 3 (its height error) is below this
  n_modes: 64
  rod_segments: 100             # the rod that carries snaps
  rod_dt: 0.002                 # bending times
  branch_change: 0.3            # relative RMS theta change beyond which the branch counts as lost
  handback_tolerance: null      # null: 3 x the larger expected model error, at least 0.002
  settle_speed: 1.0e-3          # rod rms node speed (L / T_b) below which hand-back is tried
  grid_points: 401
  stations: 201                 # drawn by the renderers, returned as truth

world:
  max_dt_s: 0.02
  time_quantum_s: 1.0e-4

optics:
  clamp_length_mm: 5.0
  clamp_height_mm: 4.0
  visible:                      # 40 px/mm, 250 mm away, slightly off-frontal, mild barrel
    width_px: 1920
    height_px: 1080
    px_per_mm: 40.0
    distance_mm: 250.0
    yaw_deg: 1.5
    pitch_deg: -2.0
    roll_deg: 0.4
    k1: -0.05
  thermal:                      # Lepton 3.x: 3.5 px/mm, 57-degree lens at 42 mm
    width_px: 160
    height_px: 120
    px_per_mm: 3.5
    distance_mm: 42.0
    yaw_deg: 6.0
    pitch_deg: 4.0
    roll_deg: -0.6
    k1: -0.08
  projector:                    # 1920 x 1080 over 40 x 22.5 mm, frontal
    px_per_mm: 48.0
    distance_mm: 200.0

projector:
  full_power_w_m2: 7500.0       # 750 mW/cm^2 at code 255
  gamma: 1.0                    # DMD PWM: linear
  refresh_hz: 60.0
  latency_s: 0.0167             # show() -> first vblank at or after now + latency

visible:
  fps: 50.0
  phase_s: 0.0
  latency_s: 0.005              # end of exposure -> frame available
  render: true
  history_frames: 16
  rendering:                    # sim.render_visible.VisibleSettings
    dtype: uint8
    background_level: 0.70
    strip_level: 0.12
    clamp_level: 0.35
    psf_sigma_px: 1.0
    noise: true
    full_well_e: 12000.0
    read_noise_e: 12.0
    exposure_fraction: 0.5
    stray_background: 0.25
    stray_strip: 0.08

thermal:
  fps: 8.7
  phase_s: 0.0
  latency_s: 0.03
  render: true
  history_frames: 8
  rendering:                    # sim.render_thermal.ThermalSettings
    psf_sigma_px: 0.5
    netd_k: 0.05
    noise: true
    mixing: radiance
    band_um: [8.0, 14.0]
    exposure_fraction: 0.1
  spots: []                     # [{x_mm, y_mm, sigma_mm, delta_k}]
  background_heating:
    gain_k_per_w_m2: 0.002      # 15 K under full power (plausible, not measured)
    time_constant_s: 10.0
    spread_mm: 1.0
  ffc:
    times_s: []
    period_s: 180.0             # HARDWARE.md: about every 3 minutes
    first_s: 180.0
    duration_s: 2.0             # the video freezes (1-3 s on the Lepton)
    imminent_s: 2.0             # flagged this long before
    startup: false              # the start-up FFC is taken as done before t = 0

faults: []
