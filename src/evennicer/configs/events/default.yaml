# The default event loss (the schema's defaults, written out): the sparse log-intensity loss
# against the map's own image at the reference pose, rotation only on event-only frames. Why each
# value was chosen: docs/design.md. Inherit it last to undo a parent's preset, e.g.
# `inherit_from: [replica/evennicer_room0.yaml, events/default.yaml]`.
# Every key a preset decides; event_only_iters and event_only_lr stay null (the tracker's own)
# in every preset.
events:
  loss: sparse
  reference: render
  kernel_sizes: [15, 9, 5]
  kernel_schedule: coarse_to_fine
  unblurred_weight: 0.0
  downsample: area
  quantize_target: false
  select_by: total
  best_pose: pre_step
  render_depth: warp
  event_only_trans_lr_factor: 0.0
  prune_refresh: 4
