# Neural reward features on the gridworld: an MLP over the entered cell's per-cell state features, the
# goal / -1 / 0 indicators of the cell (env_kwargs observation: cell_classes puts them in `observation`),
# 3 inputs -> 64 -> 64 -> 8 sigmoid features, fitted bilevel (exact theta*(phi) to the residual tolerance at
# every step, one Adam step on the MLP by the envelope theorem; docs/fit_trust.md).
# Measured, seeds 0-4 (share of the expert's exact expected return, greedy policy of the learned reward):
#   0.816 +- 0.101 (0.982, 0.734, 0.739, 0.799, 0.826), every fit status ok; 40-70 s per fit on 2 CPU cores.
#   python benchmarks/bench_bilevel_mlp.py --seeds 5 --epochs 100 --optimizers bilevel
# This is below the 0.9 target. The MLP can represent the true reward exactly (3 distinct inputs); what is
# missing is regularization: the outer steps drive the fit toward the unregularized likelihood optimum
# (|theta| = 21-55), whose goal / -1 trade-off plans worse than the linear class fit with l2 = 1
# (recipes/gridworld.yaml). The earlier input, the raw (x, y) of the cell (observation: xy, in_dims [2]),
# gives 0.596 +- 0.057 bilevel and 0.212 +- 0.957 with joint Adam: the reward is a random -1 / 0 pattern
# over the cells, which an MLP on coordinates cannot represent even when regressed on the true reward of
# every cell (greedy share -0.25 +- 0.10), and a goal-only reward already gives 0.63.
#   reirl fit --config recipes/gridworld_mlp.yaml && reirl evaluate --ckpt runs/fit/gridworld_mlp/last.ckpt
# Output (set by `reirl fit`): runs/fit/<recipe>/version_<k>/{last.ckpt,metrics.csv,config.yaml,events*},
# runs/fit/<recipe>/last.ckpt -> the newest version's last.ckpt.
seed_everything: 0
trainer:
  max_epochs: 100
model:
  features:
    class_path: reirl_torch.features.MLPFeatures
    init_args:
      in_keys: [[next, observation]]
      in_dims: [3]
      num_features: 8
      hidden: [64, 64]
  optimizer: bilevel
  lr: 0.01
  l2: 1.0
  weight_decay: 0.0001
data:
  env: gridworld
  env_kwargs: {size: 50, reward_seed: 0, observation: cell_classes}
  num_demos: 10
  num_samples: 100
  num_envs: 100
