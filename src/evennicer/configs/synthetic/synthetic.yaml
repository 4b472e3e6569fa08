# CPU-sized base for our synthetic scenes (`evennicer synth`, 320x180, Replica layout). The scene's
# camera.yaml gives the intrinsics and its meta.json the bound. Reduced from the paper's Replica
# values (configs/replica/replica.yaml) so that a 300-frame run fits a 2-core CPU:
#   rendering 16 + 8 samples (paper 32 + 16); tracking edge 20 px (paper 100 px at 1200x680);
#   mapping 30 iterations (paper 60) of 1000 pixels (the paper's; 500 left the map incomplete:
#   docs/design.md), first frame 600 (paper 1500; 300 left the first map far from converged),
#   final refinement 100 iterations (paper 300); geometry decoders: our pretrained file
#   (`evennicer pretrain-decoders`, Fourier scale 5), the paper's are not obtainable.
# Not in NICE-SLAM: a soft occupancy BCE along the mapping rays (mapping.w_occupancy, tau 1.5 cm).
# Without it the depth rendered at a mapped frame's GT pose is centimetres off and hardly changes
# with the pose, and the tracker drifts (docs/design.md, "Soft occupancy BCE in mapping").
data:
  dataset: synthetic
  path: data/synthetic/room0
decoders:
  geometry: pretrained
  fourier_scale: 5.0
rendering:
  n_samples: 16
  n_surface: 8
tracking:
  iters: 10
  pixels: 200
  lr: 0.001
  ignore_edge_w: 20
  ignore_edge_h: 20
  w_color: 0.5
mapping:
  every_frame: 5
  iters: 30
  iters_first: 600
  pixels: 1000
  window: 5
  keyframe_every: 50
  refine_iters: 100
  refine_outer: 5
  w_occupancy: 0.2
  occupancy_softness: 0.015
output:
  ckpt_every: 50
  mesh_resolution: 0.04
