# How the `hard` suite's run configs were chosen: variants on room0 (a tuning preset) with
# hand-held motion, 160x90, 150 frames, one seed. `room0_ideal` has exact depth and sharp frames,
# `room0` is the `hard` suite's own scene (Kinect depth, blur). 18 runs; its table and what it
# decided: docs/benchmarks.md, "Hard motion". `evennicer bench hard-room0 --jobs 2`.
# Variants: NICE-SLAM tau 1 with Adam alone (8 or 20 iterations) or 3 LM steps first (the
# `synthetic/handheld` default); EvenNICER tau 5 on the demo config (Adam only) with the event
# loss alone (odometry none), 6-DoF or rotation-only event odometry with map refinement on the
# event-only frames, and rotation-only odometry kept as it is (event_only_iters 0).
name: hard-room0
description: room0 hand-held (ideal and Kinect + blur), run-config variants, seed 0
scenes:
  - {name: room0_ideal, synth: {preset: room0, frames: 150, width: 160, height: 90, motion: handheld, seed: 0}}
  - {name: room0, synth: {preset: room0, frames: 150, width: 160, height: 90, motion: handheld, sensor: kinect, blur: true, seed: 0}}
methods:
  - {name: nice_adam8, config: synthetic/demo, set: ["events.enabled=false"], tau: [1, 5]}
  - {name: nice_adam20, config: synthetic/demo, set: ["events.enabled=false", "tracking.iters=20"], tau: [1]}
  - {name: nice_lm3, config: synthetic/handheld, set: ["events.enabled=false"], tau: [1]}
  - {name: ev_loss_only, config: synthetic/demo, events: true, set: ["events.enabled=true"], tau: [5]}
  - {name: ev_odo_pose, config: synthetic/demo, events: true, set: ["events.enabled=true", "events.odometry=pose"], tau: [5]}
  - {name: ev_odo_rot_refine, config: synthetic/demo, events: true, set: ["events.enabled=true", "events.odometry=rotation"], tau: [5]}
  - {name: ev_odo_rot, config: synthetic/demo, events: true, set: ["events.enabled=true", "events.odometry=rotation", "events.event_only_iters=0"], tau: [5]}
  - {name: evennicer_handheld, config: synthetic/evennicer_handheld, events: true, tau: [5]}
tau: [1]
seeds: [0]
set: ["output.ckpt_every=50"]
events_args: ["--upsample", "8"]
eval_args: ["--no-mesh", "--no-render"]
