name: point_mass_vds_h64x2
description: 'Point-mass as bundled (reproductions/point_mass.yaml), VDS only, at
  n_ep 3, hidden [64, 64]: does a cheaper VDS learn as the paper''s does? (issue 13)'
paper: 'Metrics Matter: A Closer Look on Self-Paced RL, section 5.2, Figures 3 to
  5 and 7, Table 1'
env:
  name: point_mass
  params: {}
targets:
- name: mu1
  description: 0.5 N([-3, 0.5], 1e-4 I) + 0.5 N([3, 0.5], 1e-4 I)
- name: mu2
  description: 1/2 on each of (-3, 0.5) and (3, 0.5); exp(-1000) elsewhere on grids
seeds: 10
train:
  iterations: 200
  steps_per_iteration: 4096
  n_offset: 5
  n_envs: 16
  eval_every: 5
  eval_episodes: 50
  checkpoint_every: 1
  threads: 1
  device: cpu
evaluation:
  metric: eval_discounted_return
  final_last: 3
  extra_metrics:
  - eval_success_rate
  protocol: 'Every 5 iterations and at the end: 50 episodes with contexts drawn from
    the target, deterministic policy. Final value of a run: mean of its last 3 evaluations.'
agent:
  name: ppo
  params:
    n_epochs: 4
    batch_size: 512
    gae_lambda: 0.99
    ent_coef: 0.0
    policy_kwargs:
      net_arch:
      - 128
      - 128
      - 128
      activation_fn: tanh
    learning_rate: 0.0003
    clip_range: 0.2
    vf_coef: 0.5
    max_grad_norm: 0.5
    normalize_advantage: true
curricula:
  vds:
    lr: 0.0005
    n_ep: 3
    n_batch: 40
    n_members: 5
    hidden:
    - 64
    - 64
    n_candidates: 1000
    buffer_size: null
profiles:
  paper:
    description: The paper budget, 10 seeds, VDS only.
plots:
  contexts: []
claims: []
validated_with:
  python: 3.11.7
  sprl: 0.1.0
  numpy: 2.4.6
  scipy: 1.17.1
  torch: 2.13.0+cpu
  stable-baselines3: 2.9.2
  gymnasium: 1.4.0
  gymnasium-robotics: 1.4.2
  mujoco: 3.11.0
  geomloss: 0.3.1
  pot: 0.9.7.post1
  scikit-learn: 1.9.1
