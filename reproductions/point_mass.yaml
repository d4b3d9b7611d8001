# Point-mass gate (paper section 5.2, Figures 3 to 5 and 7; REFERENCE section 3).
# Every hyperparameter is pinned here; `sprl reproduce point_mass --dry-run` lists the runs.
name: point_mass
description: >-
  Point-mass through a gate with context (gate position, gate width) in [-4, 4] x [0.5, 8].
  Targets mu1 (two narrow Gaussians at gates (-3, 0.5) and (3, 0.5)) and mu2 (the same two
  points as atoms). Metric: mean discounted return on the target (gamma 0.95, horizon 100).
paper: "Metrics Matter: A Closer Look on Self-Paced RL, section 5.2, Figures 3 to 5 and 7, Table 1"
env:
  name: point_mass
  params: {}
targets:
  - name: mu1
    description: 0.5 N([-3, 0.5], 1e-4 I) + 0.5 N([3, 0.5], 1e-4 I)
  - name: mu2
    description: 1/2 on each of (-3, 0.5) and (3, 0.5); exp(-1000) elsewhere on grids
seeds: 10
# Budget of the reference code: 200 iterations of n_step = 4096 env steps, no curriculum update
# in the first n_offset = 5 iterations.
train:
  iterations: 200
  steps_per_iteration: 4096
  n_offset: 5
  n_envs: 16  # learns as 8 do and is ~1.3x faster (docs/performance.md)
  eval_every: 5
  eval_episodes: 50
  checkpoint_every: 1
  threads: 1
  device: cpu
evaluation:
  metric: eval_discounted_return
  final_last: 3
  extra_metrics: [eval_success_rate]
  protocol: >-
    Every 5 iterations and at the end: 50 episodes with contexts drawn from the target,
    deterministic policy. Final value of a run: mean of its last 3 evaluations.
agent:
  name: ppo
  params:
    n_epochs: 4
    batch_size: 512
    gae_lambda: 0.99
    ent_coef: 0.0
    policy_kwargs:
      net_arch: [128, 128, 128]
      activation_fn: tanh
    learning_rate: 0.0003
    clip_range: 0.2
    vf_coef: 0.5
    max_grad_norm: 0.5
    normalize_advantage: true
# Every curriculum with the paper's hyperparameters (Tables 1 to 3) and every other
# parameter of its Params model pinned (values of sprl 0.1.0's defaults).
curricula:
  default: {}
  random: {}
  g_sprl:
    delta: 4.0
    epsilon: 0.25
    std_lower_bound: [0.2, 0.1875]
    kl_threshold: 8000.0
    estimator: {kind: auto, value: discounted_return, bandwidth: null, history: 500, window: 10}
    kl_samples: 1000
    atom_std: 0.01
    atom_radius: 0.01
    gtol: 0.0001
    xtol: 1.0e-06
    maxiter: 200
    snapshot_samples: 500
  np_sprl:
    delta: 4.0
    epsilon: 0.25
    entropy_lower_bound: 4.0
    kl_threshold: 1000.0
    grid: null
    estimator: {kind: auto, value: discounted_return, bandwidth: null, history: 500, window: 10}
    tol: 0.0001
  wb_sprl:
    delta: 4.0
    delta_h: 6.0
    epsilon: 0.25
    n_particles: 500
    n_candidates: 1000
    blur: 0.01
    scaling: 0.9
    ot_backend: auto
    estimator: {kind: auto, value: discounted_return, bandwidth: null, history: 500, window: 10}
  currot:
    delta: 4.0
    epsilon: 0.25
    n_particles: 500
    buffer_size: null
    n_line_search: 10
    blur: 0.01
    scaling: 0.9
    ot_backend: auto
    estimator: {kind: auto, value: discounted_return, bandwidth: null, history: 500, window: 10}
  alp_gmm:
    {p_rand: 0.2, n_rollout: 100, s_buffer: 500, k_min: 2, k_max: 10, n_init: 1, value: discounted_return}
  goal_gan:
    delta_noise: 0.1
    n_rollout: 200
    p_success: 0.3
    rollouts_per_goal: 2
    r_min: 0.25
    r_max: 0.75
    generator_layers: [256, 256]
    discriminator_layers: [128, 128]
    noise_dim: null
    gan_steps: 250
    pretrain_steps: 500
    pretrain_samples: 1000
    batch_size: 64
    lr: 0.001
    buffer_distance: 0.01
    value: success
    replay: once        # the reference code's: a replayed goal is played once, unlabelled
    gan: reference      # the reference code's GAN (docs/baselines.md, GoalGAN)
  acl:
    {eta: 0.01, eps: 0.2, grid: null, beta: 0.0, alpha: null, value: discounted_return}
  plr:
    {rho: 0.3, beta: 0.3, p: 0.7, buffer_size: 100, min_fill: null, score: max_mc, lam: 0.95}
  vds:
    lr: 0.0005
    n_ep: 3
    n_batch: 40
    n_members: 5
    hidden: [128, 128, 128]
    n_candidates: 1000
    buffer_size: null
profiles:
  paper:
    description: The full budget (200 x 4096 steps, 10 seeds, every curriculum).
  quick:
    description: >-
      The paper's per-run budget and evaluation protocol (200 x 4096 steps, n_offset 5, 50
      target episodes every 5 iterations), 3 seeds, the curricula the claims compare plus
      Default and Random: 30 runs. Measured 2026-12-15: 0.61 CPU-hours, about 20 minutes on 2
      quiet cores with --jobs 2; every claim holds (docs/results/point_mass-quick).
    seeds: 3
    curricula: [default, random, g_sprl, np_sprl, wb_sprl]
  short:
    description: >-
      A quarter of the budget (50 of 200 iterations), 3 seeds, 30 evaluation episodes every 10
      iterations. No curriculum has left the easy tasks by then, so the claims are shown but
      not enforced.
    iterations: 50
    seeds: 3
    eval_every: 10
    eval_episodes: 30
    curricula: [default, g_sprl, np_sprl, wb_sprl]
    enforce_claims: false
  smoke:
    description: >-
      Minutes: target mu1, 4 curricula, 2 seeds, 6 iterations of 2048 steps (evaluated every
      2, so the curves have points). Claims are shown but not enforced (the budget is far too
      small for them to hold).
    iterations: 6
    steps_per_iteration: 2048
    n_offset: 1
    eval_every: 2
    eval_episodes: 20
    seeds: 2
    targets: [mu1]
    curricula: [default, g_sprl, np_sprl, wb_sprl]
    enforce_claims: false
# The context plots (the paper's Figures 4, 5 and 7) show the self-paced variants.
plots:
  contexts: [g_sprl, np_sprl, wb_sprl, currot]
claims:
  - id: np-not-above-g-mu1
    text: "Point-mass mu1: NP-SPRL does not beat G-SPRL on the final discounted return."
    kind: not_greater
    a: np_sprl
    b: g_sprl
    targets: [mu1]
  - id: g-fails-mu2
    text: "Point-mass mu2: G-SPRL solves no target task (success rate below 0.1)."
    kind: below
    a: g_sprl
    value: 0.1
    metric: eval_success_rate
    targets: [mu2]
  - id: np-fails-mu2
    text: "Point-mass mu2: NP-SPRL solves no target task (success rate below 0.1)."
    kind: below
    a: np_sprl
    value: 0.1
    metric: eval_success_rate
    targets: [mu2]
  - id: wb-above-g
    text: "Point-mass: WB-SPRL beats G-SPRL, for mu1 and mu2."
    kind: greater
    a: wb_sprl
    b: g_sprl
  - id: wb-above-np
    text: "Point-mass: WB-SPRL beats NP-SPRL, for mu1 and mu2."
    kind: greater
    a: wb_sprl
    b: np_sprl
validated_with:
  {python: 3.11.7, sprl: 0.1.0, numpy: 2.4.6, scipy: 1.17.1, torch: 2.13.0+cpu, stable-baselines3: 2.9.2,
    gymnasium: 1.4.0, gymnasium-robotics: 1.4.2, mujoco: 3.11.0, geomloss: 0.3.1, pot: 0.9.7.post1,
    scikit-learn: 1.9.1}
