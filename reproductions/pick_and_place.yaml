# Pick-and-place start-state curriculum (paper section 5.3, Figures 7, 8; REFERENCE section 3).
name: pick_and_place
description: >-
  FetchPickAndPlace; the context c in [0, 1] indexes the states of one recorded scripted
  demonstration, and the episode starts in state tau(c). Targets mu1 (narrow Gaussian at
  c = 0) and mu2 (Dirac at 0). Metric: success rate from the start of the demonstration.
paper: "Metrics Matter: A Closer Look on Self-Paced RL, section 5.3, Figures 7 and 8, Table 1"
env:
  name: pick_and_place
  params: {demo_seed: 0}
targets:
  - name: mu1
    description: narrow Gaussian at c = 0
  - name: mu2
    description: Dirac at c = 0
seeds: 10
# The paper gives no iteration budget (choice): 200 iterations of n_step = 3000 env steps
# (600k steps), n_offset = 25 as in Table 1.
train:
  iterations: 200
  steps_per_iteration: 3000
  n_offset: 25
  n_envs: 8
  eval_every: 5
  eval_episodes: 20
  checkpoint_every: 1
  threads: 1
  device: cpu
evaluation:
  metric: eval_success_rate
  final_last: 3
  extra_metrics: [eval_success_length]
  protocol: >-
    Every 5 iterations and at the end: 20 episodes from c = 0 (the env's test contexts),
    deterministic policy. Final value of a run: mean of its last 3 evaluations.
agent:
  name: sac
  params:
    train_freq: 5
    gradient_steps: 8  # = train.n_envs: SB3 counts train_freq in vectorised steps, so one
                       # gradient step per 5 env steps (the paper) needs n_envs steps per call
    batch_size: 512
    buffer_size: 100000
    learning_rate: 0.0003
    policy_kwargs:
      net_arch: [128, 128, 128]
      activation_fn: tanh
    tau: 0.005
    learning_starts: 100
    ent_coef: auto
    target_update_interval: 1
# Every curriculum with the paper's hyperparameters (Tables 1 to 3) and every other
# parameter of its Params model pinned (values of sprl 0.1.0's defaults).
curricula:
  default: {}
  random: {}
  g_sprl:
    delta: 0.5
    epsilon: 0.5
    std_lower_bound: null
    kl_threshold: 8000.0
    estimator: {kind: window, value: success, bandwidth: null, history: 500, window: 10}
    kl_samples: 1000
    atom_std: 0.01
    atom_radius: 0.01
    gtol: 0.0001
    xtol: 1.0e-06
    maxiter: 200
    snapshot_samples: 500
  np_sprl:
    delta: 0.5
    epsilon: 0.5
    entropy_lower_bound: null
    kl_threshold: 1000.0
    grid: null
    estimator: {kind: window, value: success, bandwidth: null, history: 500, window: 10}
    tol: 0.0001
  wb_sprl:
    delta: 0.5
    delta_h: 0.8
    epsilon: 0.13
    n_particles: 500
    n_candidates: 1000
    blur: 0.01
    scaling: 0.9
    ot_backend: auto
    estimator: {kind: window, value: success, bandwidth: null, history: 500, window: 10}
  currot:
    delta: 0.5
    epsilon: 0.13
    n_particles: 500
    buffer_size: null
    n_line_search: 10
    blur: 0.01
    scaling: 0.9
    ot_backend: auto
    estimator: {kind: window, value: success, bandwidth: null, history: 500, window: 10}
  alp_gmm:
    {p_rand: 0.2, n_rollout: 50, s_buffer: 500, k_min: 2, k_max: 10, n_init: 1, value: discounted_return}
  goal_gan:
    delta_noise: 0.1
    n_rollout: 50
    p_success: 0.2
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
    {eta: 0.05, eps: 0.05, grid: null, beta: 0.0, alpha: null, value: discounted_return}
  plr:
    {rho: 0.3, beta: 0.45, p: 0.7, buffer_size: 100, min_fill: null, score: max_mc, lam: 0.95}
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
    description: The chosen full budget (200 x 3000 steps, 10 seeds, every curriculum).
  quick:
    description: >-
      The chosen per-run budget (200 x 3000 SAC steps, n_offset 25, 20 episodes every 5
      iterations), 3 seeds, the curricula the claims compare plus Random: 24 results from 21
      runs (Random's runs are shared between the two targets).
    seeds: 3
    curricula: [default, random, np_sprl, wb_sprl]
  short:
    description: >-
      60 of 200 iterations, 3 seeds, the methods the claims compare; claims shown but not
      enforced.
    iterations: 60
    n_offset: 10
    seeds: 3
    curricula: [default, np_sprl, wb_sprl]
    enforce_claims: false
  smoke:
    description: Minutes; 2 curricula, 1 seed, 3 iterations of 600 steps; claims not enforced.
    iterations: 3
    steps_per_iteration: 600
    n_offset: 1
    eval_every: 0
    eval_episodes: 5
    seeds: 1
    targets: [mu1]
    curricula: [default, wb_sprl]
    enforce_claims: false
# The context plots (the paper's Figures 4, 5 and 7) show the self-paced variants.
plots:
  contexts: [g_sprl, np_sprl, wb_sprl, currot]
claims:
  - id: wb-solves
    text: "Pick-and-place: WB-SPRL reaches about 100% success (mean within 0.1 of 1)."
    kind: approx
    a: wb_sprl
    value: 1.0
    tol: 0.1
  - id: wb-short
    text: "Pick-and-place: WB-SPRL completes the task in about 13 steps (mean within 5)."
    kind: approx
    a: wb_sprl
    value: 13
    tol: 5
    metric: eval_success_length
  - id: default-fails
    text: "Pick-and-place: Default SAC fails (success rate below 0.1)."
    kind: below
    a: default
    value: 0.1
  - id: np-fails
    text: "Pick-and-place: NP-SPRL fails (success rate below 0.1)."
    kind: below
    a: np_sprl
    value: 0.1
validated_with:
  {python: 3.11.7, sprl: 0.1.0, numpy: 2.4.6, scipy: 1.17.1, torch: 2.13.0+cpu, stable-baselines3: 2.9.2,
    gymnasium: 1.4.0, gymnasium-robotics: 1.4.2, mujoco: 3.11.0, geomloss: 0.3.1, pot: 0.9.7.post1,
    scikit-learn: 1.9.1}
