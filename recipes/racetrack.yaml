# RE-IRL on the racetrack (paper section 5.1; the default 204-cell track, docs/tabular_envs.md): 10 expert demonstrations (horizon 40), 100 trajectories
# sampled from the uniform policy (pi = U), the 3 reward features (finish, off-track, constant).
#   reirl fit --config recipes/racetrack.yaml
#   reirl evaluate --ckpt runs/fit/racetrack/last.ckpt
# Output (set by `reirl fit`): runs/fit/<recipe>/version_<k>/{last.ckpt,metrics.csv,config.yaml,events*},
# runs/fit/<recipe>/last.ckpt -> the newest version's last.ckpt.
seed_everything: 0
trainer:
  max_epochs: 20
  enable_progress_bar: true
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
  env: racetrack
  num_demos: 10
  num_samples: 100
  num_envs: 100
