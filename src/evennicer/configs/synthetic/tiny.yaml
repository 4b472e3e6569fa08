# Tiny runs for tests and CI: 64x48 scenes, 10-20 frames, few iterations and samples
# (everything reduced; results are not meaningful, only that every path runs).
inherit_from: synthetic.yaml
rendering:
  n_samples: 8
  n_surface: 4
tracking:
  iters: 3
  pixels: 64
  ignore_edge_w: 4
  ignore_edge_h: 4
mapping:
  every_frame: 3
  iters: 3
  iters_first: 10
  pixels: 96
  keyframe_every: 6
  refine_iters: 4
  refine_outer: 2
output:
  ckpt_every: 5
  mesh_resolution: 0.1
