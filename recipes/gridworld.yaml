# RE-IRL on the 50x50 gridworld (paper section 5.2): 10 expert demonstrations (horizon 100), 10
# uniformly sampled trajectories, reward-class indicator features (goal, -1, 0).
#   reirl fit --config recipes/gridworld.yaml
seed_everything: 0
trainer:
  max_epochs: 20
  default_root_dir: runs/gridworld
  logger:
    - class_path: lightning.pytorch.loggers.CSVLogger
      init_args: {save_dir: runs/gridworld, name: csv}
    - class_path: lightning.pytorch.loggers.TensorBoardLogger
      init_args: {save_dir: runs/gridworld, name: tensorboard}
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args: {dirpath: runs/gridworld/checkpoints, save_last: true, every_n_epochs: 1}
model:
  features: model
  optimizer: lbfgs
  lr: 1.0
  l2: 1.0
data:
  env: gridworld
  env_kwargs: {size: 50, reward_seed: 0}
  num_demos: 10
  num_samples: 10
  num_envs: 10
