# Neural reward features on the gridworld: an MLP over the entered cell's per-cell state features, the
# goal / -1 / 0 indicators of the cell (env_kwargs observation: cell_classes puts them in `observation`),
# 3 inputs -> 64 -> 64 -> 8 sigmoid features, fitted bilevel (exact theta*(phi) to the residual tolerance at
# every step, Adam steps on the MLP by the envelope theorem; docs/fit_trust.md).
# The prior is on the reward, not on theta (l2_on: reward): l2/2 times the mean squared reward theta . f(u) over
# the distinct inputs u of the data (here the 3 cell classes), which no rescaling or alignment of the features
# can shrink. Declared before the confirmation run, with the reason: with l2/2 |theta|^2 instead, the outer
# steps saturate all 8 sigmoid features into goal indicators (uniform samples almost never enter the goal, so
# the likelihood grows without bound along it and only the prior limits it): the -1 / 0 distinction is lost
# and the fit plans like a goal-only reward (0.816 +- 0.101 on seeds 0-4). l2 = 1 is the library default,
# unchanged. The fit stops when the reward meets Eq. (7) as a reward of the inputs themselves (the outer
# problem's residual, which no feature map can beat); max_epochs is only a safety cap.
# Measured (share of the expert's exact expected return, greedy policy of the learned reward; every fit status
# ok, Eq. (7) and outer residual <= 1e-5, 1 epoch, 2-6 s per fit): 0.940 +- 0.040 on run seeds 0-4, 0.921 +- 0.023
# on seeds 5-9 (development seeds 10-14: 0.951 +- 0.031); on another gridworld (reward_seed 1), 0.794 +- 0.287,
# where one seed (0.286) fails as the linear class fit does at every l2 (docs/fit_trust.md).
#   python benchmarks/bench_bilevel_mlp.py --seeds 10 --epochs 100 --optimizers bilevel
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
  l2_on: reward
  weight_decay: 0.0001
data:
  env: gridworld
  env_kwargs: {size: 50, reward_seed: 0, observation: cell_classes}
  num_demos: 10
  num_samples: 100
  num_envs: 100
