# Config of checkpoints/nbv_houses.pt: a model soup (`python -m gennbv_warp.checkpoint soup`) of six fine-tunes of the
# policy shipped before it by evolution strategies on its output layer (`python -m gennbv_warp.head_es`, 64 pairs x 32
# buildings a generation, sigma 0.01, lr 1e-3, 319-333 generations each; four with `--score both --score_views 20,30`,
# one of them `--score_views 10,20,30`, and two with `--score scanned --score_views 20,30`; docs/training.md,
# "Twenty-fourth session"). Its infos["soup"] names the six and infos["head_es"] the first one's settings. Only
# mlp.4 (the head's output layer) differs from the policy shipped before (the rest within float rounding), itself
# a soup: the mean of the actor weights of four policies from one start and with one config (below): the policy
# shipped before that, the mixture
# fine-tuned with the reward on the scanned CR's gain over the share still uncovered (docs/training.md, "Eighth
# session"; 300 iterations, 120.0 M env-steps since the mixture's start), and three fine-tunes of that policy with the
# ground-truth teacher (docs/training.md, "Tenth session" and "Eleventh session"), 133.5 M env-steps in all. The
# start's fine-tune:
#   python train.py --task nbv_houses --num_envs 4096 --headless --max_minutes 3 --set save_interval=25 \
#     --scenes houses-train:0.4,structures-train:0.3,zeroad-train:0.3 --num_scenes 256 \
#     --set actions.orbit_step=1.5707963267948966 --set sim.move_waypoints=4 --init_from checkpoints/nbv_houses.pt \
#     --set sim.coverage_metric=scanned --set rewards.scales.coverage=0 --set rewards.scales.remaining_coverage=10 \
#     --critic_warmup 10
# then continued with --resume for 4.5 more minutes (--set save_interval=50).
task: nbv_houses
iterations: 300
env_steps: 120029184  # the start's; the soup's sources add 13.5 M
task_cfg:
  env:
    num_envs: 4096
    max_episode_length: 100
    send_timeouts: false
    eval_views: null
    seed: 1
  sim:
    res: 64
    fov_deg: 90.0
    far: 40.0
    obs_res: 64
    color: gray
    num_frames: 2
    grid_res: 20
    grid_lo:
    - -10.0
    - -10.0
    - 0.0
    grid_hi:
    - 10.0
    - 10.0
    - 10.0
    logodds_unit: 0.05
    c_free: -1
    c_occ: 20
    l_min: -100
    l_max: 100
    occ_threshold: 0.5
    coverage_metric: scanned
    integrate_misses: true
    integrate_res: 32
    integrate_max_block: 8
    integrate_weight_free: true
    collision_radius: 0.5
    collision_substep: 0.5
    pose_lo:
    - -10.0
    - -10.0
    - 0.0
    pose_hi:
    - 10.0
    - 10.0
    - 10.0
    reject_colliding: false
    move_waypoints: 4
    initial_pose:
    - 0.0
    - 0.0
    - 9.5
    - -1.5707963267948966
    - 0.0
    light_pos:
    - 20.0
    - 10.0
    - 30.0
    ambient: 0.15
    use_graph: true
    bvh_constructor: null
    bvh_leaf_size: null
    store_hits: false
    store_occupancy_prob: true
  actions:
    pos_lo: null
    pos_hi: null
    margin: 0.05
    pitch_range:
    - -1.5707963267948966
    - 1.5707963267948966
    yaw_range:
    - -3.141592653589793
    - 3.141592653589793
    discrete: false
    bins_per_dim:
    - 10
    - 10
    - 10
    - 7
    - 12
    mode: orbit
    orbit_step: 1.5707963267948966
    orbit_gap:
    - 1.0
    - 8.0
    orbit_height:
    - 0.2
    - 1.5
    aim_span:
    - 0.7853981633974483
    - 0.7853981633974483
    aim_height: 0.5
    orbit_clearance: 1.0
  observations:
    use_grid: true
    use_frames: true
    frames: gray
    use_poses: true
    pose_history: null
    grid_dtype: float32
  rewards:
    scales:
      coverage: 0.0
      collision: -5.0
      step: -0.05
      completion: 5.0
      remaining_coverage: 10.0
      action_bound: -0.1
    step_penalty_after: 30
    remaining_floor: 0.05
    completion_coverage: 0.99
    terminate_on_collision: true
    terminate_on_completion: true
  domain_rand:
    randomize_scene: true
    randomize_yaw: true
    yaw_range:
    - -3.141592653589793
    - 3.141592653589793
    randomize_scale: true
    scale_range:
    - 0.9
    - 1.0
  curriculum:
    enabled: false
    num_levels: 5
    max_init_level: 1
    promote_coverage: 0.9
    demote_coverage: 0.6
  scenes:
    spec: houses-train:0.4,structures-train:0.3,zeroad-train:0.3
    count: 256
train_cfg:
  num_steps_per_env: 24
  save_interval: 50
  experiment_name: nbv_houses
  run_name: remain2
  logger: tensorboard
  check_for_nan: true
  obs_groups:
    actor:
    - grid
    - frames
    - poses
    critic:
    - grid
    - frames
    - poses
  torch_compile_mode: null
  algorithm:
    class_name: PPO
    num_learning_epochs: 2
    num_mini_batches: 2
    clip_param: 0.2
    gamma: 0.95
    lam: 0.95
    value_loss_coef: 1.0
    entropy_coef: 0.005
    learning_rate: 0.0003
    max_grad_norm: 1.0
    optimizer: adam
    use_clipped_value_loss: true
    schedule: fixed
    desired_kl: 0.01
    share_cnn_encoders: true
    use_mixed_precision: true
  actor:
    class_name: gennbv_warp.policies.model:MultiSourceModel
    hidden_dims:
    - 256
    - 256
    activation: elu
    embed_dim: 256
    grid_channels:
    - 16
    - 32
    frame_channels:
    - 16
    - 32
    pose_hidden_dims:
    - 256
    grid_kernels:
    - 2
    - 2
    frame_kernels:
    - 4
    - 2
    channels_last: true
    distribution_cfg:
      class_name: GaussianDistribution
      init_std: 0.5
      std_type: log
    bounded_mean: false
  critic:
    class_name: gennbv_warp.policies.model:MultiSourceModel
    hidden_dims:
    - 256
    - 256
    activation: elu
    embed_dim: 256
    grid_channels:
    - 16
    - 32
    frame_channels:
    - 16
    - 32
    pose_hidden_dims:
    - 256
    grid_kernels:
    - 2
    - 2
    frame_kernels:
    - 4
    - 2
    channels_last: true
  multi_gpu: null
