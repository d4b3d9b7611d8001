# Stump tracks (paper section 5.4; TeachMyAgent; REFERENCE section 3).
name: stump_tracks
description: >-
  BipedalWalker ("old classic" body) on a track of stumps; context (stump height mean h,
  spacing). Two task spaces: "mostly unfeasible" [0, 9] x [0, 6] and "mostly trivial"
  [-3, 3] x [0, 6]; the curriculum target is uniform over the task space; the test set is the
  same 10 x 10 grid over [0, 3] x [0, 6] in both. Metric: % of test tasks mastered (episodic
  return > 230, deterministic policy).
paper: "Metrics Matter: A Closer Look on Self-Paced RL, section 5.4 (TeachMyAgent stump tracks)"
env:
  name: stump_tracks
  params: {variant: default}
targets:
  - name: mostly_unfeasible
    target: uniform
    env_params: {variant: mostly_unfeasible}
    description: uniform over [0, 9] x [0, 6]
  - name: mostly_trivial
    target: uniform
    env_params: {variant: mostly_trivial}
    description: uniform over [-3, 3] x [0, 6]
# TeachMyAgent's protocol (16 seeds, 20M env steps) rather than the 10 seeds of the other
# experiments (choice): the claims compare against its published numbers.
seeds: 16
# 1000 iterations of 20000 env steps = 20M steps; updates start at once (n_offset 0).
train:
  iterations: 1000
  steps_per_iteration: 20000
  n_offset: 0
  n_envs: 8
  eval_every: 25
  eval_episodes: 100
  checkpoint_every: 1
  threads: 1
  device: cpu
evaluation:
  metric: eval_mastered
  final_last: 1
  extra_metrics: [eval_return]
  protocol: >-
    Every 25 iterations (500k steps) and at the end: the 100 test tasks of the 10 x 10 grid,
    deterministic policy; % mastered = share with episodic return > 230. Final value: the last
    evaluation (as TeachMyAgent reports it).
agent:
  name: sac
  params:
    policy_kwargs:
      net_arch: [400, 300]
      activation_fn: relu
    learning_rate: 0.001
    ent_coef: 0.005
    batch_size: 1000
    buffer_size: 2000000
    gamma: 0.99
    learning_starts: 10000
# Every curriculum with the paper's hyperparameters (Tables 1 to 3) and every other
# parameter of its Params model pinned (values of sprl 0.1.0's defaults).
curricula:
  random: {}
  alp_gmm:
    {p_rand: 0.2, n_rollout: 250, s_buffer: 500, k_min: 2, k_max: 10, n_init: 1, value: return}
  g_sprl:
    delta: 160.0
    epsilon: 0.25
    std_lower_bound: null
    kl_threshold: 8000.0
    estimator: {kind: auto, value: return, bandwidth: null, history: 500, window: 10}
    kl_samples: 1000
    atom_std: 0.01
    atom_radius: 0.01
    gtol: 0.0001
    xtol: 1.0e-06
    maxiter: 200
    snapshot_samples: 500
  wb_sprl:
    delta: 160.0
    delta_h: 270.0
    epsilon: 0.25
    n_particles: 500
    n_candidates: 1000
    blur: 0.01
    scaling: 0.9
    ot_backend: auto
    estimator: {kind: auto, value: return, bandwidth: null, history: 500, window: 10}
profiles:
  paper:
    description: TeachMyAgent's budget (20M steps, 16 seeds).
  quick:
    description: >-
      TeachMyAgent's per-run budget (20M SAC steps, evaluated every 500k steps), 3 seeds, every
      curriculum of the spec. Far beyond a 2-core machine: see docs/reproductions.md for the
      measured steps/s and the projected CPU-hours.
    seeds: 3
  short:
    description: >-
      3 seeds, 2M env steps (a tenth of the budget); claims shown but not enforced.
    iterations: 100
    eval_every: 20
    seeds: 3
    enforce_claims: false
  smoke:
    description: >-
      Minutes; 2 curricula, 1 seed, target mostly_trivial, 2 iterations of 2000 steps, SAC
      starting to learn after 500 steps; claims not enforced.
    iterations: 2
    steps_per_iteration: 2000
    eval_every: 0
    seeds: 1
    targets: [mostly_trivial]
    curricula: [random, wb_sprl]
    agent_params: {learning_starts: 500, batch_size: 256, buffer_size: 100000}
    enforce_claims: false
# The context plots (the paper's Figures 4, 5 and 7) show the self-paced variants.
plots:
  contexts: [g_sprl, wb_sprl]
claims:
  - id: wb-above-g
    text: "Stump tracks: WB-SPRL improves on G-SPRL (SPDL) in both task spaces."
    kind: greater
    a: wb_sprl
    b: g_sprl
  - id: wb-above-alp-unfeasible
    text: "Stump tracks, mostly unfeasible: WB-SPRL is top, above ALP-GMM."
    kind: greater
    a: wb_sprl
    b: alp_gmm
    targets: [mostly_unfeasible]
  - id: wb-above-random-unfeasible
    text: "Stump tracks, mostly unfeasible: WB-SPRL is top, above Random."
    kind: greater
    a: wb_sprl
    b: random
    targets: [mostly_unfeasible]
  - id: alp-above-wb-trivial
    text: "Stump tracks, mostly trivial: WB-SPRL is behind ALP-GMM."
    kind: greater
    a: alp_gmm
    b: wb_sprl
    targets: [mostly_trivial]
validated_with:
  {python: 3.11.7, sprl: 0.1.0, numpy: 2.4.6, scipy: 1.17.1, torch: 2.13.0+cpu, stable-baselines3: 2.9.2,
    gymnasium: 1.4.0, gymnasium-robotics: 1.4.2, mujoco: 3.11.0, geomloss: 0.3.1, pot: 0.9.7.post1,
    scikit-learn: 1.9.1}
