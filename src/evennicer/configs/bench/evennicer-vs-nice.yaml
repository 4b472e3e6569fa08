# EvenNICER against NICE-SLAM at tau = 5 on the eight synthetic presets, 5 seeds, with the
# event-loss variants that chose the default: 8 presets x 5 methods x 5 seeds = 200 runs.
# Scenes: 160x90, 40 frames at speed 2 (2 cm per frame, 10 cm between RGB-D frames), events by
# ESIM at 4 fixed sub-frames per frame interval. Runs: the CPU presets synthetic/nice_tau5 and
# synthetic/evennicer_tau5 at the demo's iterations (tracking 8 x 150 px, mapping 15 x 300 px,
# 300 on frame 0, final refinement 50) and the event render at scale 0.3 (48x27 rays, the size
# the paper's 0.15 gives at 320x180); no mesh. Methods: `nice_x` = NICE-SLAM with the
# constant-speed guess between RGB-D frames; `default` = EvenNICER's default event loss; then the
# default with one choice undone each: samples at two depth renders of the guess and the pruning
# pass on every iteration (`depth_initial`, the default before), the last RGB-D depth warped to
# the guess with the pruning pass every iteration (`warp`) or every 2nd (`warp_pr2`; the default
# reuses it for 4); `faithful` = synthetic/evennicer_tau5 with events/faithful.yaml (the authors'
# code as it ran: dense loss, GT reference, GT depth on event-only frames), added later
# (issue #23): 8 x 6 x 5 = 240 runs with it.
# Eval: ATE and RPE only. Table 3 holds the per-scene ATE mean ± std over seeds with F(n), RPE,
# s/frame and tracking seconds per RGB-D / event-only frame; the groups table the four presets
# the defaults were tuned on against the other four; `compare` the per-scene verdict.
# `evennicer bench evennicer-vs-nice --jobs 2`; its tables: docs/benchmarks.md, "EvenNICER vs NICE-SLAM".
name: evennicer-vs-nice
description: 8 synthetic presets (160x90, 40 frames, speed 2) at tau 5, nice_x vs evennicer default, 3 event-loss variants and the faithful loss, 5 seeds
scenes:
  - {name: room0, synth: {preset: room0, frames: 40, width: 160, height: 90, speed: 2.0, seed: 0}}
  - {name: room1, synth: {preset: room1, frames: 40, width: 160, height: 90, speed: 2.0, seed: 0}}
  - {name: office0, synth: {preset: office0, frames: 40, width: 160, height: 90, speed: 2.0, seed: 0}}
  - {name: office2, synth: {preset: office2, frames: 40, width: 160, height: 90, speed: 2.0, seed: 0}}
  - {name: room2, synth: {preset: room2, frames: 40, width: 160, height: 90, speed: 2.0, seed: 0}}
  - {name: office1, synth: {preset: office1, frames: 40, width: 160, height: 90, speed: 2.0, seed: 0}}
  - {name: office3, synth: {preset: office3, frames: 40, width: 160, height: 90, speed: 2.0, seed: 0}}
  - {name: office4, synth: {preset: office4, frames: 40, width: 160, height: 90, speed: 2.0, seed: 0}}
held_out: [room2, office1, office3, office4]
methods:
  - {name: nice_x, config: synthetic/nice_tau5}
  - {name: default, config: synthetic/evennicer_tau5, events: true}
  - {name: depth_initial, config: synthetic/evennicer_tau5, events: true,
     set: ["events.render_depth=initial", "events.prune_refresh=1"]}
  - {name: warp, config: synthetic/evennicer_tau5, events: true,
     set: ["events.render_depth=warp", "events.prune_refresh=1"]}
  - {name: warp_pr2, config: synthetic/evennicer_tau5, events: true,
     set: ["events.render_depth=warp", "events.prune_refresh=2"]}
  - {name: faithful, config: synthetic/evennicer_tau5_faithful, events: true}
compare: [default, nice_x]
tau: [5]
seeds: [0, 1, 2, 3, 4]
set: ["tracking.iters=8", "tracking.pixels=150", "tracking.ignore_edge_w=10", "tracking.ignore_edge_h=10",
      "mapping.iters=15", "mapping.iters_first=300", "mapping.pixels=300", "mapping.refine_iters=50",
      "events.scale=0.3", "output.mesh=false"]
events_args: ["--upsample", "4"]
eval_set: []
eval_args: ["--no-mesh", "--no-render"]
