# Maze (paper section 5.1, Figure 2; REFERENCE section 3).
name: maze
description: >-
  A sphere in a square ring maze (MuJoCo); context = goal position in [-3, 15]^2; sparse
  reward 1 within 0.15 of the goal. Target mu: uniform over the whole box (most goals lie in
  walls or the inner block). Metric: success rate on mu; the success rate on the feasible
  goals is reported beside it.
paper: "Metrics Matter: A Closer Look on Self-Paced RL, section 5.1, Figure 2, Table 1"
env:
  name: maze
  params: {batched: true}
targets:
  - name: uniform
    description: uniform over [-3, 15]^2 (evaluation also reports the feasible goals)
seeds: 10
# Budget of the reference code: 400 iterations of n_step = 10000 env steps.
train:
  iterations: 400
  steps_per_iteration: 10000
  n_offset: 5
  n_envs: 8
  eval_every: 10
  eval_episodes: 100
  checkpoint_every: 1
  threads: 1
  device: cpu
evaluation:
  metric: eval_success_rate
  final_last: 3
  extra_metrics: [eval_feasible_success_rate]
  protocol: >-
    Every 10 iterations and at the end: 100 goals drawn from mu (and 100 from the feasible
    goals), deterministic policy. Final value of a run: mean of its last 3 evaluations.
agent:
  name: ppo
  params:
    n_epochs: 10
    batch_size: 500
    gae_lambda: 0.995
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
    delta: 0.65
    epsilon: 0.25
    std_lower_bound: null
    kl_threshold: 8000.0
    estimator: {kind: auto, value: success, bandwidth: null, history: 500, window: 10}
    kl_samples: 1000
    atom_std: 0.01
    atom_radius: 0.01
    gtol: 0.0001
    xtol: 1.0e-06
    maxiter: 200
    snapshot_samples: 500
  np_sprl:
    delta: 0.65
    epsilon: 0.25
    entropy_lower_bound: null
    kl_threshold: 1000.0
    grid: 50
    estimator: {kind: auto, value: success, bandwidth: null, history: 500, window: 10}
    tol: 0.0001
  wb_sprl:
    delta: 0.65
    delta_h: 0.9
    epsilon: 1.0
    n_particles: 500
    n_candidates: 1000
    blur: 0.01
    scaling: 0.9
    ot_backend: auto
    # The reference code's kernel bandwidth 0.3 * eps_M (docs/results/maze-quick/RUN.md).
    estimator: {kind: auto, value: success, bandwidth: 0.3, history: 500, window: 10}
  currot:
    delta: 0.65
    epsilon: 1.0
    n_particles: 500
    buffer_size: null
    n_line_search: 10
    blur: 0.01
    scaling: 0.9
    ot_backend: auto
    estimator: {kind: auto, value: success, bandwidth: null, history: 500, window: 10}
  alp_gmm:
    {p_rand: 0.2, n_rollout: 100, s_buffer: 500, k_min: 2, k_max: 10, n_init: 1, value: discounted_return}
  goal_gan:
    delta_noise: 0.1
    n_rollout: 100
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
    n_ep: 10
    n_batch: 40
    n_members: 5
    hidden: [128, 128, 128]
    n_candidates: 1000
    buffer_size: null
profiles:
  paper:
    description: The full budget (400 x 10000 steps, 10 seeds, every curriculum).
  quick:
    description: >-
      The paper's per-run budget and evaluation protocol (400 x 10000 steps, n_offset 5, 100
      goals every 10 iterations), 3 seeds, the curricula the claims compare plus Default and
      Random: 15 runs. Measured (2026-12-15, 2-core Xeon VM): about 15.5 CPU-minutes per run,
      3.9 CPU-hours in all, about 2 hours on 2 quiet cores with --jobs 2.
    seeds: 3
    curricula: [default, random, g_sprl, np_sprl, wb_sprl]
  short:
    description: >-
      A quarter of the budget (100 of 400 iterations), 3 seeds; claims shown but not enforced.
    iterations: 100
    seeds: 3
    curricula: [default, g_sprl, np_sprl, wb_sprl]
    enforce_claims: false
  smoke:
    description: Minutes; 2 curricula, 1 seed, 3 iterations of 2000 steps; claims not enforced.
    iterations: 3
    steps_per_iteration: 2000
    n_offset: 1
    eval_every: 0
    eval_episodes: 20
    seeds: 1
    curricula: [default, wb_sprl]
    enforce_claims: false
# The context plots (the paper's Figures 4, 5 and 7) show the self-paced variants.
plots:
  contexts: [g_sprl, np_sprl, wb_sprl, currot]
claims:
  - id: np-above-g
    text: "Maze: NP-SPRL beats G-SPRL on the final success rate."
    kind: greater
    a: np_sprl
    b: g_sprl
  - id: wb-above-g
    text: "Maze: WB-SPRL beats G-SPRL on the final success rate."
    kind: greater
    a: wb_sprl
    b: g_sprl
  - id: np-above-default
    text: "Maze: NP-SPRL beats Default (training on mu)."
    kind: greater
    a: np_sprl
    b: default
  - id: wb-above-default
    text: "Maze: WB-SPRL beats Default (training on mu)."
    kind: greater
    a: wb_sprl
    b: default
validated_with:
  {python: 3.11.7, sprl: 0.1.0, numpy: 2.4.6, scipy: 1.17.1, torch: 2.13.0+cpu, stable-baselines3: 2.9.2,
    gymnasium: 1.4.0, gymnasium-robotics: 1.4.2, mujoco: 3.11.0, geomloss: 0.3.1, pot: 0.9.7.post1,
    scikit-learn: 1.9.1}
