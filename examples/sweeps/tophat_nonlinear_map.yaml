# The top-hat's threshold map with the nonlinear (elastica) theory: alpha_c over the end
# shortening eps and the lit width, for a centred top-hat on clamped ends. The shallow theory
# scales as sqrt(eps) (alpha_per_sqrt_eps constant in eps); this map shows where the nonlinear
# arch departs from that. 8 x 9 = 72 theory points (about 4 s in all on two cores).
#   labctl sweep examples/sweeps/tophat_nonlinear_map.yaml --out tophat-map/
#   labctl sweep report tophat-map/
version: 1
kind: sweep
name: tophat-nonlinear-map
base:
  model: theory
  theory: {profile: rect, width: 0.7, offset: 0.0, bc: clamped, eps: 0.012, method: nonlinear}
parameters:
  grid:
    theory.eps: [0.005, 0.0085, 0.012, 0.02, 0.03, 0.05, 0.08, 0.12]
    theory.width: [0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]
figures:
  alpha: threshold.alpha
  alpha_per_sqrt_eps: threshold.alpha_per_sqrt_eps
  transition: threshold.transition
  mechanism: mechanism
  energy_per_eps: energy_release.per_eps
