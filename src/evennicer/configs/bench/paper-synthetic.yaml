# The paper's Table 1 / Table 2 / success-rate grid on our eight synthetic presets at CPU size:
# 8 presets x tau in {1, 3, 5} x {nice, evennicer} x 3 seeds = 144 runs.
# Scenes: 320x180, 200 frames, `fast` motion (the hard case: >= 5 cm between RGB-D frames at tau 5).
# Iterations: those of the bundled CPU configs synthetic/nice and synthetic/evennicer.
# Depth L1: 100 views of 200x200 px (the paper: 1000 of 500x500); 200k points per mesh as the paper.
# `evennicer bench paper-synthetic --jobs 2` (or --executor ray [--address HOST:PORT]).
name: paper-synthetic
description: 8 synthetic presets x tau {1,3,5} x {nice, evennicer} x 3 seeds, CPU size
scenes:
  - {name: room0, synth: {preset: room0, frames: 200, width: 320, height: 180, fast: true, seed: 0}}
  - {name: room1, synth: {preset: room1, frames: 200, width: 320, height: 180, fast: true, seed: 0}}
  - {name: room2, synth: {preset: room2, frames: 200, width: 320, height: 180, fast: true, seed: 0}}
  - {name: office0, synth: {preset: office0, frames: 200, width: 320, height: 180, fast: true, seed: 0}}
  - {name: office1, synth: {preset: office1, frames: 200, width: 320, height: 180, fast: true, seed: 0}}
  - {name: office2, synth: {preset: office2, frames: 200, width: 320, height: 180, fast: true, seed: 0}}
  - {name: office3, synth: {preset: office3, frames: 200, width: 320, height: 180, fast: true, seed: 0}}
  - {name: office4, synth: {preset: office4, frames: 200, width: 320, height: 180, fast: true, seed: 0}}
methods:
  - name: nice
    config: synthetic/nice
    set: ["events.enabled=false"]
  - name: evennicer
    config: synthetic/evennicer
    events: true
    set: ["events.enabled=true"]
tau: [1, 3, 5]
seeds: [0, 1, 2]
set: []
eval_set: ["eval.mesh_samples=200000", "eval.depth_views=100", "eval.depth_view_size=200"]
eval_args: []
