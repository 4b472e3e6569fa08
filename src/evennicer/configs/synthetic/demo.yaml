# The demo's runs (160x90, 40 frames): the CPU preset with fewer iterations so that three runs
# fit the 3-minute target on 2 CPU cores (tracking 8 iterations / 150 pixels, mapping 15 / 300,
# first frame 200: 150 left the first map far from converged; no final colour refinement, which
# took a third of a run and only changes colours).
inherit_from: synthetic.yaml
tracking:
  iters: 8
  pixels: 150
  ignore_edge_w: 10
  ignore_edge_h: 10
mapping:
  iters: 15
  iters_first: 200
  pixels: 300
  color_refine: false
output:
  mesh_resolution: 0.06
