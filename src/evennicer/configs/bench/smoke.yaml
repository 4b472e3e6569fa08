# Smoke suite for CI: two tiny synthetic scenes (64x48, 10 frames), NICE vs EvenNICER at tau = 3,
# one seed, few iterations (the run config `synthetic/tiny`). `evennicer bench smoke --jobs 2`.
# The event render runs at scale 0.5 (24x32 px): at the default 0.15 a 64x48 frame is 7x9 px,
# smaller than the blur kernel.
name: smoke
description: two tiny scenes, nice vs evennicer at tau 3, seed 0 (CI)
scenes:
  - name: room0_tiny
    synth: {preset: room0, frames: 10, width: 64, height: 48, seed: 0}
  - name: office0_tiny
    synth: {preset: office0, frames: 10, width: 64, height: 48, seed: 0}
methods:
  - name: nice
    config: synthetic/tiny
    set: ["events.enabled=false"]
  - name: evennicer
    config: synthetic/tiny
    events: true
    set: ["events.enabled=true", "events.scale=0.5"]
tau: [3]
seeds: [0]
set: ["output.ckpt_every=1000"]
eval_set: ["eval.mesh_samples=20000", "eval.depth_views=4", "eval.depth_view_size=32", "eval.psnr_frames=2"]
eval_args: []
