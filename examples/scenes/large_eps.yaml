# A strongly compressed arch (eps = 15%): beyond the shallow theory (5% height error there),
# so shape.model auto picks the nonlinear elastica. Everything else as the lab's rig.
version: 1
kind: scene
name: large-eps
strip:
  eps: 0.15
shape:
  model: auto
