# Replica office1 (reference 3.2: the config bound, equal to the marching-cubes bound).
inherit_from: replica.yaml
data:
  path: Datasets/Replica/office1
  events_path: Datasets/replica_gt_png/office1
grid:
  bound: [[-5.3, 6.5], [-5.1, 6.0], [-4.5, 5.2]]
output:
  dir: output/Replica/office1
