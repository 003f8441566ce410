# RE-IRL on the 50x50 gridworld (paper section 5.2): 10 expert demonstrations (horizon 100), 10
# uniformly sampled trajectories, reward-class indicator features (goal, -1, 0).
#   reirl fit --config recipes/gridworld.yaml
# Output (set by `reirl fit`): runs/fit/<recipe>/version_<k>/{last.ckpt,metrics.csv,config.yaml,events*},
# runs/fit/<recipe>/last.ckpt -> the newest version's last.ckpt.
seed_everything: 0
trainer:
  max_epochs: 20
model:
  features: model
  # Declared before any run (unchanged from the previous figure; reirl_torch.reproduce.tabular.FIGURE2_REIRL):
  # L-BFGS to convergence with an l2 = 1 Gaussian prior, epsilon = 0. Why: the library default; it gives the
  # unique finite maximizer even when the plain dual is unbounded, and needs no stopping rule. The paper's
  # optimizer (optimizer: subgradient, Eq. 8 ascent from theta = 0) needs a number of steps the paper does not
  # state; docs/reproduction.md reports RE-IRL against it (steps 1..1000) and against l2, chosen from nothing.
  optimizer: lbfgs
  lr: 1.0
  # l2 = 1.0 is the library default (reirl_torch.fit.DEFAULT_L2); `--model.regularization auto` chooses l2 from
  # held-out demonstrations instead (docs/fit_trust.md). Fits stop once Eq. (7) holds; max_epochs is a cap.
  l2: 1.0
data:
  env: gridworld
  env_kwargs: {size: 50, reward_seed: 0}
  num_demos: 10
  num_samples: 10
  num_envs: 10
