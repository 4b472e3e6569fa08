# A reduced subset of paper-synthetic that fits a shared 2-core CPU (about 5-10 min per run at load 15-20):
# 2 presets (room0, office0) x tau in {1, 5} x {nice, evennicer} x 1 seed = 8 runs, on 64x48
# scenes of 15 frames with `fast` motion and the tiny run config (synthetic/tiny: 8 + 4 samples,
# 3 tracking / 3 mapping iterations). Far below the paper's sizes: a plumbing-level table, not a
# result. `evennicer bench paper-synthetic-mini --jobs 2`.
name: paper-synthetic-mini
description: room0, office0 at 64x48, 15 frames x tau {1,5} x {nice, evennicer} x seed 0, tiny config
scenes:
  - {name: room0, synth: {preset: room0, frames: 15, width: 64, height: 48, fast: true, seed: 0}}
  - {name: office0, synth: {preset: office0, frames: 15, width: 64, height: 48, fast: true, seed: 0}}
methods:
  - name: nice
    config: synthetic/tiny
    set: ["events.enabled=false"]
  - name: evennicer
    config: synthetic/tiny
    events: true
    set: ["events.enabled=true", "events.scale=0.5"]
tau: [1, 5]
seeds: [0]
set: ["output.ckpt_every=1000"]
eval_set: ["eval.mesh_samples=200000", "eval.depth_views=50", "eval.depth_view_size=100", "eval.psnr_frames=5"]
eval_args: []
