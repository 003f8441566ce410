# RE-IRL on MuJoCo HalfCheetah-v5 (gymnasium's, batched by reirl_torch.envs.locomotion; 6 torques in [-1, 1]) with the
# locomotion protocol's estimator (docs/long_horizon.md; reirl_torch.reproduce.locomotion.PROTOCOL, variant reirl_linear):
# * a fixed 1000-step horizon completed by an absorbing state (horizon_handling: absorbing; AbsorbingFeatures);
#   HalfCheetah never ends early, so the indicator stays 0 and the estimator is the plain segment estimator;
# * the dual's trajectories are the 20-step segments of every demonstration and sample (segment_length: 20),
#   counted undiscounted (gamma: 1), so the counts and the weights sum the same steps;
# * U = the samplers' mixture (baseline: mixture): every weight is 1, the reward is relative to the samplers;
# * one round: 100 episodes of the shipped behaviour-cloned actor (reirl_torch/data/halfcheetah_bc.pt, cloned from the
#   20 shipped demonstrations) with a fixed pre-tanh scale 0.3, the middle of the protocol's three noisy samplers;
# * a reward linear in the entered observation (each entry divided by its std over the 20 shipped demonstrations)
#   plus a constant, and the absorbing indicator: a convex dual whose bounded / attained / converged test is exact;
#   l2 = 1, the library's default prior (the protocol's).
# The expert (reirl_torch/data/halfcheetah_expert.pt) is PPO on the true reward, 1M frames, seed 0: it returns ~1530
# and runs on its back; its 20 deterministic episodes are halfcheetah_demos.pt.
#   reirl fit --config recipes/halfcheetah.yaml   # runs/fit/halfcheetah/version_<k>/; last.ckpt -> the newest
#   reirl recover --ckpt runs/fit/halfcheetah/last.ckpt --out runs/halfcheetah_recover --frames 1000000
seed_everything: 0
trainer:
  max_epochs: 1
model:
  features:
    class_path: reirl_torch.features.AbsorbingFeatures
    init_args:
      base:
        class_path: reirl_torch.features.PolynomialFeatures
        init_args:
          in_keys: [[next, observation]]
          in_dims: [17]
          degree: 1
          scale: [0.122539, 0.531206, 0.417578, 0.490128, 0.361905, 0.625727, 0.440429, 0.171775, 1.0694, 0.806828, 1.41614, 7.81831, 9.14388, 8.43219, 11.401, 11.0203, 4.28557]
          bias: true
  gamma: 1.0
  optimizer: lbfgs
  lbfgs_max_iter: 500
  l2: 1.0
data:
  env: halfcheetah
  demos_path: package://reirl_torch/data/halfcheetah_demos.pt
  num_demos: 10
  num_samples: 100
  num_envs: 25
  sampling_policy:
    class_path: reirl_torch.ppo.SavedPolicy
    init_args:
      path: package://reirl_torch/data/halfcheetah_bc.pt
      scale: 0.3
  baseline: mixture
  horizon_handling: absorbing
  segment_length: 20
