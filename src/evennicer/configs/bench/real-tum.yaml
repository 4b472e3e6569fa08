# Real data: the first 300 frames of TUM fr1/rpy (fast hand-held rotation, Kinect v1) in
# ../shared/data/tum_fr1_rpy_300 (`--root` names the folder holding it). NICE-SLAM with every
# frame RGB-D, NICE-SLAM with RGB-D every 3rd frame (constant-speed guess between), EvenNICER with
# RGB-D every 3rd frame and events simulated once on the frames at the run's 320x240 grid.
# `evennicer bench real-tum --root ../shared/data --jobs 2` (about an hour on 2 cores per seed).
name: real-tum
description: TUM fr1/rpy first 300 frames, CPU presets tum/cpu, tum/cpu_tau3, tum/cpu_evennicer_tau3
root: ../shared/data
scenes:
  - name: fr1_rpy_300
    path: "{root}/tum_fr1_rpy_300"
    dataset: tum
    events_config: tum/cpu_evennicer_tau3
methods:
  - name: nice
    config: tum/cpu
    tau: [1]
  - name: nice_cs
    config: tum/cpu_tau3
    tau: [3]
  - name: evennicer
    config: tum/cpu_evennicer_tau3
    events: true
    tau: [3]
seeds: [0]
set: []
eval_set: []
eval_args: ["--no-render"]
