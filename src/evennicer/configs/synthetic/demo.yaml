# The demo's runs (160x90, 60 frames): the CPU preset with fewer iterations so that three runs
# take a few minutes (tracking 8 iterations / 150 pixels, mapping 15 / 300, first frame 300:
# 150 left the first map far from converged).
inherit_from: synthetic.yaml
tracking:
  iters: 8
  pixels: 150
  ignore_edge_w: 10
  ignore_edge_h: 10
mapping:
  iters: 15
  iters_first: 300
  pixels: 300
  refine_iters: 50
output:
  mesh_resolution: 0.06
