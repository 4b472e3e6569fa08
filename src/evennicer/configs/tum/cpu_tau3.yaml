# NICE-SLAM on a TUM sequence at CPU size with RGB-D on every 3rd frame only; the frames between
# take the constant-speed guess (events.baseline: extrapolate). The baseline of cpu_evennicer_tau3.
inherit_from: cpu.yaml
events:
  enabled: false
  rgbd_every: 3
  baseline: extrapolate
