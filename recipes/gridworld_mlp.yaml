# Neural reward features on the gridworld: an MLP on the (x, y) coordinates of the entered cell, learned
# jointly with theta (Adam). The dual is then no longer concave in (theta, MLP weights): the fit finds a
# local optimum that depends on the seed. Compare with recipes/gridworld.yaml (class indicators):
#   reirl fit --config recipes/gridworld_mlp.yaml && reirl evaluate --ckpt runs/fit/gridworld_mlp/last.ckpt
# Output (set by `reirl fit`): runs/fit/<recipe>/version_<k>/{last.ckpt,metrics.csv,config.yaml,events*},
# runs/fit/<recipe>/last.ckpt -> the newest version's last.ckpt.
seed_everything: 0
trainer:
  max_epochs: 300
model:
  features:
    class_path: reirl_torch.features.MLPFeatures
    init_args:
      in_keys: [[next, observation]]
      in_dims: [2]
      num_features: 8
      hidden: [64, 64]
  optimizer: adam
  lr: 0.01
  l2: 1.0
  weight_decay: 0.0001
data:
  env: gridworld
  env_kwargs: {size: 50, reward_seed: 0}
  num_demos: 10
  num_samples: 100
  num_envs: 100
