# NICE-SLAM on a hand-held synthetic scene (`evennicer synth SCENE --motion handheld --sensor kinect
# --blur`, 160x90): the demo's sizes (16 + 8 samples, mapping every 5th frame 15 x 300 px, first
# frame 200), and 3 Levenberg-Marquardt steps on the RGB-D residuals before the 8 Adam iterations
# of each RGB-D frame. Adam moves the pose by about its lr (0.001) per iteration, so 8 of them
# correct well under a degree, while the constant-speed guess of hand-held motion is degrees off
# (docs/design.md, "A few Levenberg-Marquardt steps"; docs/benchmarks.md, "Hard motion"). The
# base of the `bench hard` suite; RGB-D every frame (tau 1) unless events.rgbd_every says
# otherwise (the frames between then take the constant-speed pose).
inherit_from: demo.yaml
tracking:
  lm_iters: 3
