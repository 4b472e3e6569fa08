# NICE-SLAM on a hand-held synthetic scene (`evennicer synth SCENE --motion handheld --sensor kinect
# --blur`, 160x90): the demo's sizes (16 + 8 samples, mapping every 5th frame 15 x 300 px, first
# frame 200). This is the base of the `bench hard` suite; RGB-D every frame (tau 1) unless
# events.rgbd_every says otherwise (the frames between then take the constant-speed pose).
inherit_from: demo.yaml
