# The paper's Table 1 / Table 2 / success-rate grid on our eight synthetic presets at CPU size:
# 8 presets x tau in {1, 3, 5} x {nice, evennicer} x 3 seeds = 144 runs.
# Scenes: 160x90, 40 frames at speed 2 (2 cm per frame: 10 cm between RGB-D frames at tau 5, the
# paper's hard case), events by ESIM at 8 fixed sub-frames per frame interval.
# Iterations: the demo's run config synthetic/demo (16 + 8 samples; tracking 8 x 150 px; mapping
# every 5 frames 15 x 300 px, 200 on frame 0, no final colour refinement); EvenNICER adds the
# event loss of its default mode.
# Eval: 200k points per mesh (the paper), 50 depth-L1 views of 200x200 px (the paper: 1000 of
# 500x500), PSNR/SSIM on 5 frames.
# `evennicer bench paper-synthetic --jobs 2` (or --executor ray [--address HOST:PORT]); its
# tables and time: docs/benchmarks.md, "Evaluation and benchmark sweeps".
name: paper-synthetic
description: 8 synthetic presets (160x90, 40 frames) x tau {1,3,5} x {nice, evennicer} x 3 seeds
scenes:
  - {name: room0, synth: {preset: room0, frames: 40, width: 160, height: 90, speed: 2.0, seed: 0}}
  - {name: room1, synth: {preset: room1, frames: 40, width: 160, height: 90, speed: 2.0, seed: 0}}
  - {name: room2, synth: {preset: room2, frames: 40, width: 160, height: 90, speed: 2.0, seed: 0}}
  - {name: office0, synth: {preset: office0, frames: 40, width: 160, height: 90, speed: 2.0, seed: 0}}
  - {name: office1, synth: {preset: office1, frames: 40, width: 160, height: 90, speed: 2.0, seed: 0}}
  - {name: office2, synth: {preset: office2, frames: 40, width: 160, height: 90, speed: 2.0, seed: 0}}
  - {name: office3, synth: {preset: office3, frames: 40, width: 160, height: 90, speed: 2.0, seed: 0}}
  - {name: office4, synth: {preset: office4, frames: 40, width: 160, height: 90, speed: 2.0, seed: 0}}
methods:
  - name: nice
    config: synthetic/demo
    set: ["events.enabled=false"]
  - name: evennicer
    config: synthetic/demo
    events: true
    set: ["events.enabled=true"]
tau: [1, 3, 5]
seeds: [0, 1, 2]
set: ["output.ckpt_every=1000"]
events_args: ["--upsample", "8"]
eval_set: ["eval.mesh_samples=200000", "eval.depth_views=50", "eval.depth_view_size=200",
           "eval.psnr_frames=5"]
eval_args: []
