# The paper's grid on Replica (NICE-SLAM layout), for users who have it:
#   evennicer bench replica --root /path/to/Replica
# {root}/<scene>/ holds results/ and traj.txt; GT meshes culled by the GT frustums are read from
# {root}/cull_replica_mesh/<scene>.ply (NICE-SLAM's download_cull_replica_mesh.sh) and culled again
# here (a no-op for them); event images from {root}/<scene>/events (the authors' PNGs or our HDF5).
# 8 scenes x tau {1, 3, 5} x {nice, evennicer} x 3 seeds, full-size configs replica/<scene>.
name: replica
description: Replica room0-office4 x tau {1,3,5} x {nice, evennicer} x 3 seeds (needs --root)
root: null
scenes:
  - {name: room0, path: "{root}/room0", dataset: replica, gt_mesh: "{root}/cull_replica_mesh/room0.ply", events_path: "{root}/room0/events"}
  - {name: room1, path: "{root}/room1", dataset: replica, gt_mesh: "{root}/cull_replica_mesh/room1.ply", events_path: "{root}/room1/events"}
  - {name: room2, path: "{root}/room2", dataset: replica, gt_mesh: "{root}/cull_replica_mesh/room2.ply", events_path: "{root}/room2/events"}
  - {name: office0, path: "{root}/office0", dataset: replica, gt_mesh: "{root}/cull_replica_mesh/office0.ply", events_path: "{root}/office0/events"}
  - {name: office1, path: "{root}/office1", dataset: replica, gt_mesh: "{root}/cull_replica_mesh/office1.ply", events_path: "{root}/office1/events"}
  - {name: office2, path: "{root}/office2", dataset: replica, gt_mesh: "{root}/cull_replica_mesh/office2.ply", events_path: "{root}/office2/events"}
  - {name: office3, path: "{root}/office3", dataset: replica, gt_mesh: "{root}/cull_replica_mesh/office3.ply", events_path: "{root}/office3/events"}
  - {name: office4, path: "{root}/office4", dataset: replica, gt_mesh: "{root}/cull_replica_mesh/office4.ply", events_path: "{root}/office4/events"}
methods:
  - name: nice
    config: "replica/{scene}"
    set: ["events.enabled=false"]
  - name: evennicer
    config: "replica/{scene}"
    events: true
    set: ["events.enabled=true"]
tau: [1, 3, 5]
seeds: [0, 1, 2]
set: []
eval_set: ["eval.mesh_samples=200000", "eval.depth_views=1000", "eval.depth_view_size=500", "eval.icp=true"]
eval_args: []
