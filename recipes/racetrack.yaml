# RE-IRL on the racetrack (paper section 5.1; the default 204-cell track, docs/tabular_envs.md): 10 expert demonstrations (horizon 40), 100 trajectories
# sampled from the uniform policy (pi = U), the 3 reward features (finish, off-track, constant).
#   reirl fit --config recipes/racetrack.yaml
#   reirl evaluate --ckpt runs/racetrack/checkpoints/last.ckpt
seed_everything: 0
trainer:
  max_epochs: 20
  default_root_dir: runs/racetrack
  enable_progress_bar: true
  logger:
    - class_path: lightning.pytorch.loggers.CSVLogger
      init_args: {save_dir: runs/racetrack, name: csv}
    - class_path: lightning.pytorch.loggers.TensorBoardLogger
      init_args: {save_dir: runs/racetrack, name: tensorboard}
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args: {dirpath: runs/racetrack/checkpoints, save_last: true, every_n_epochs: 1}
model:
  features: model
  # Declared before any run (unchanged from the previous figure; reirl_torch.reproduce.tabular.FIGURE2_REIRL):
  # L-BFGS to convergence with an l2 = 1 Gaussian prior, epsilon = 0. Why: the library default; it gives the
  # unique finite maximizer even when the plain dual is unbounded, and needs no stopping rule. The paper's
  # optimizer (optimizer: subgradient, Eq. 8 ascent from theta = 0) needs a number of steps the paper does not
  # state; docs/reproduction.md reports RE-IRL against it (steps 1..1000) and against l2, chosen from nothing.
  optimizer: lbfgs
  lr: 1.0
  l2: 1.0
data:
  env: racetrack
  num_demos: 10
  num_samples: 100
  num_envs: 100
