# Replica office2 (reference 3.2: the config bound, equal to the marching-cubes bound).
inherit_from: replica.yaml
data:
  path: Datasets/Replica/office2
  events_path: Datasets/replica_gt_png/office2
grid:
  bound: [[-5.0, 4.6], [-4.4, 6.9], [-2.8, 3.1]]
output:
  dir: output/Replica/office2
