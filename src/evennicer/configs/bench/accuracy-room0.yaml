# SLAM accuracy at full frame rate: NICE-SLAM (`synthetic/nice`, every frame RGB-D) on the room0
# preset at the synthetic default size (320x180, 300 frames at 30 fps, about 1 cm and 0.2 degrees
# per frame), one run. Eval: ATE, and the mesh against the GT mesh culled to the GT frustums and
# by occlusion (Co-SLAM's protocol, `eval.cull: occlusion`), 200k points per mesh, no ICP,
# completion ratio at 5 cm; no depth L1, no PSNR. Targets: ATE RMSE <= 2 cm, completion ratio
# >= 85 %. NICE-SLAM's frustum-only culling of the same run:
# `evennicer eval BENCH/runs/room0/nice_tau1_seed0 --set eval.cull=frustum --set eval.depth_views=0 --no-render`.
# `evennicer bench accuracy-room0` (about 8 minutes on 2 cores); its figures: docs/benchmarks.md,
# "SLAM accuracy".
name: accuracy-room0
description: NICE-SLAM at tau 1 on room0 (320x180, 300 frames), ATE and mesh completion, one run
scenes:
  - {name: room0, synth: {preset: room0, frames: 300}}
methods:
  - {name: nice, config: synthetic/nice}
tau: [1]
seeds: [0]
set: []
eval_set: ["eval.cull=occlusion", "eval.mesh_samples=200000", "eval.completion_threshold=0.05",
           "eval.depth_views=0"]
eval_args: ["--no-render"]
