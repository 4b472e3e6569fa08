# Hard motion (issue #20): the eight synthetic presets with hand-held motion (median 70 deg/s,
# 90th percentile >= 105 deg/s; the centre up to 0.3 m/s with reversals), Kinect v1 depth and
# 20 ms motion blur; 160x90, 150 frames (5 s); events by ESIM on 8 sharp sub-frame renders per
# frame interval. NICE-SLAM at tau 1 and 5 (constant speed) against EvenNICER at tau 5, 3 seeds:
# 72 runs. Defaults were chosen on room0, room1, office0, office2 only; the tables report the
# other four apart (held_out), and they run first, so that a sweep cut short still reports them.
# Eval: ATE and RPE only (--no-mesh --no-render) to fit the time.
# `evennicer bench hard --jobs 2`; its table and time: docs/benchmarks.md, "Hard motion".
name: hard
description: 8 hand-held synthetic presets (160x90, 150 frames, Kinect depth, blur) x {nice tau 1, 5; evennicer tau 5} x 3 seeds
scenes:
  - {name: room2, synth: {preset: room2, frames: 150, width: 160, height: 90, motion: handheld, sensor: kinect, blur: true, seed: 0}}
  - {name: office1, synth: {preset: office1, frames: 150, width: 160, height: 90, motion: handheld, sensor: kinect, blur: true, seed: 0}}
  - {name: office3, synth: {preset: office3, frames: 150, width: 160, height: 90, motion: handheld, sensor: kinect, blur: true, seed: 0}}
  - {name: office4, synth: {preset: office4, frames: 150, width: 160, height: 90, motion: handheld, sensor: kinect, blur: true, seed: 0}}
  - {name: room0, synth: {preset: room0, frames: 150, width: 160, height: 90, motion: handheld, sensor: kinect, blur: true, seed: 0}}
  - {name: room1, synth: {preset: room1, frames: 150, width: 160, height: 90, motion: handheld, sensor: kinect, blur: true, seed: 0}}
  - {name: office0, synth: {preset: office0, frames: 150, width: 160, height: 90, motion: handheld, sensor: kinect, blur: true, seed: 0}}
  - {name: office2, synth: {preset: office2, frames: 150, width: 160, height: 90, motion: handheld, sensor: kinect, blur: true, seed: 0}}
held_out: [room2, office1, office3, office4]
methods:
  - name: nice
    config: synthetic/handheld
    set: ["events.enabled=false"]
    tau: [1, 5]
  - name: evennicer
    config: synthetic/evennicer_handheld
    events: true
    tau: [5]
tau: [1, 5]
seeds: [0, 1, 2]
set: ["output.ckpt_every=50"]
events_args: ["--upsample", "8"]
eval_set: []
eval_args: ["--no-mesh", "--no-render"]
