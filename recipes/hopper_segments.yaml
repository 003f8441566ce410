# RE-IRL on MuJoCo Hopper-v5 with the long-horizon estimator (docs/long_horizon.md), as iterated RE-IRL:
# * a fixed 1000-step horizon: an episode that ends early moves to an absorbing state with its own feature
#   (horizon_handling: absorbing; AbsorbingFeatures), instead of zero padding;
# * the dual's trajectories are the 20-step segments of every demonstration and every sample (segment_length: 20),
#   counted undiscounted (gamma: 1), so the counts and the weights sum the same steps;
# * U = the mixture of every round's sampler (baseline: mixture): every weight is 1, in every round and every
#   segment; the learned reward is relative to the samplers, and the reference moves with each round;
# * round 0: 100 episodes of the shipped behaviour-cloned actor with a fixed pre-tanh scale 0.3 (reirl_torch.ppo.SavedPolicy;
#   the middle of the long-horizon ablation's noisy-BC samplers); then, after each fit, a PPO round on the current
#   reward (25 episodes, 25k PPO frames warm-started from the BC actor) joins the mixture: 2 rounds;
# * a reward linear in the entered observation (each entry divided by its std over the 20 shipped demonstrations) plus
#   a constant, and the absorbing indicator: the dual is convex, and every fit's bounded / attained / converged test
#   is exact at l2 = 0; l2 = 1, the project's default prior (the ablation's l2 = 0 Hopper fits have no finite maximizer).
#   reirl fit --config recipes/hopper_segments.yaml   # runs/fit/hopper_segments/version_<k>/; last.ckpt -> the newest
#   reirl recover --ckpt runs/fit/hopper_segments/last.ckpt --out runs/hopper_segments_recover --frames 500000
# Measured (seed 0, docs/long_horizon.md): the fit is ok (bounded, attained, converged, tilted ESS 42%); recover gives
# 0.27 of the expert: the reward ranks expert > standing > falling, but a fresh PPO on it learns to stand.
seed_everything: 0
trainer:
  max_epochs: 3
model:
  features:
    class_path: reirl_torch.features.AbsorbingFeatures
    init_args:
      base:
        class_path: reirl_torch.features.PolynomialFeatures
        init_args:
          in_keys: [[next, observation]]
          in_dims: [11]
          degree: 1
          scale: [0.156718, 0.0827688, 0.122817, 0.146799, 0.591946, 0.572071, 1.5341, 1.52596, 1.65522, 2.84131, 6.10389]
          bias: true
  gamma: 1.0
  optimizer: lbfgs
  lbfgs_max_iter: 500
  l2: 1.0
data:
  env: hopper
  demos_path: package://reirl_torch/data/hopper_demos.pt
  num_demos: 10
  num_samples: 100
  num_envs: 25
  sampling_policy:
    class_path: reirl_torch.ppo.SavedPolicy
    init_args:
      path: package://reirl_torch/data/hopper_bc.pt
      scale: 0.3
  baseline: mixture
  horizon_handling: absorbing
  segment_length: 20
  resample_every: 1
  max_rounds: 2
  resample_size: 25
  round_trainer: ppo
  round_kwargs:
    total_frames: 25000
    num_envs: 16
    frames_per_batch: 2048
    num_epochs: 10
    minibatch_size: 128
    lr: 0.0003
    gamma: 0.99
    lmbda: 0.95
    standardize: scale
    init_policy: package://reirl_torch/data/hopper_bc.pt
