# The paper's equations (slam/event_loss.py): the dense loss, blurred term only (one 9x9
# kernel), area-sum events and area-mean image, float target; event-only frames render
# without GT depth (the depth rendered at the initial guess places the surface samples); best
# pose by the total loss, pre-step. Combine with a scene preset (later parents win):
# `inherit_from: [synthetic/evennicer_tau5.yaml, events/paper.yaml]`.
# Every key a preset decides; event_only_iters and event_only_lr stay null (the tracker's own)
# in every preset.
events:
  loss: dense
  reference: gt
  kernel_sizes: [9]
  kernel_schedule: sum
  unblurred_weight: 0.0
  downsample: area
  quantize_target: false
  select_by: total
  best_pose: pre_step
  render_depth: initial
  event_only_trans_lr_factor: 1.0
  prune_refresh: 1
