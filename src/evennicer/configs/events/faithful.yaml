# The authors' published EvenNICER code as it ran, bugs included (slam/event_loss.py): the
# current frame's GT depth places the event-render samples even on event-only frames
# (render_depth: gt, the leak), the unblurred term at weight 1 (their YAML's 0 is ignored), the
# blurred target rounded to uint8, NEAREST down-sampling, the best pose by the event loss alone
# with the post-step off-by-one. replica/replica.yaml inherits it.
# Every key a preset decides; event_only_iters and event_only_lr stay null (the tracker's own)
# in every preset.
events:
  loss: dense
  reference: gt
  kernel_sizes: [9]
  kernel_schedule: sum
  unblurred_weight: 1.0
  downsample: nearest
  quantize_target: true
  select_by: event
  best_pose: post_step
  render_depth: gt
  event_only_trans_lr_factor: 1.0
  prune_refresh: 1
