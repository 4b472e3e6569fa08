# EvenNICER-SLAM on Replica office2 with the paper's settings (reference 1.1, event table):
# tau = 5, lambda 0.025, s = 0.15, one 9x9 kernel, the authors' Event-Net (generator: unet with
# weights you trained or have) and their event PNGs. faithful = the authors' code as it ran
# (GT-depth leak, unblurred term at weight 1 although unblurred_weight is 0 in their YAML,
# uint8 target, NEAREST down-sampling, best pose by event loss, post-step).
# The faithful keys come from events/faithful.yaml (through replica.yaml). Our honest event loss:
# a file with `inherit_from: [replica/evennicer_office2.yaml, events/default.yaml]` (or events/paper.yaml).
# Needs Replica + a GPU for useful speed.
inherit_from: office2.yaml
events:
  enabled: true
  rgbd_every: 5
  generator: unet
  weight: 0.025
  scale: 0.15
  kernel_sizes: [9]
  kernel_weights: [1.0]
mapping:
  every_frame: 5
