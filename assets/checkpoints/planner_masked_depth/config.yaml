train:
  reward: vbc
  obs: masked_depth
  num_envs: 512
  iterations: 150
  seed: 0
  out: out/planner_masked_depth
  pool_size: 2048
  num_threads: 1
  resume: null
  gorm_selection: top_reachability
  gorm_candidates: 16
  support_collision_weight: 0.0
  ppo:
    num_steps_per_env: 24
    learning_rate: 0.001
    num_learning_epochs: 5
    num_mini_batches: 4
    clip_param: 0.2
    gamma: 0.99
    lam: 0.95
    entropy_coef: 0.005
    desired_kl: 0.01
    max_grad_norm: 1.0
    init_noise_std: 0.8
    hidden_dims:
    - 128
    - 64
    cnn_channels:
    - 8
    - 16
    - 16
    cnn_kernels:
    - 5
    - 3
    - 3
    cnn_strides:
    - 2
    - 2
    - 2
env:
  num_envs: 512
  reward: vbc
  obs: masked_depth
  episode_high_level_steps: 150
  heights_m:
  - 0.0
  - 0.3
  - 0.75
  - 1.0
  pool_size: 2048
  require_candidates: true
  sequential_pool: false
  resample_heading: true
  seed: 0
  joint_obs_noise_std_rad: 0.02
  gorm_selection: top_reachability
  gorm_build_candidates: 1024
  gorm_build_proposals: 8192
  twin:
    lag_tau_s: 0.28
    drive_lag_tau_s: 0.02
    noise_std: null
    control_dt_s: 0.02
  masked_depth:
    width: 48
    height: 27
    supersample: 2
    depth_noise_m: 0.002
    hole_probability: 0.15
    look_at: true
    tracking_steps_per_high_level: 8
  masked_depth_noise: true
  annotation:
    top_grasp_prob_by_height:
    - - 0.0
      - 1.0
    - - 0.3
      - 0.5
    - - 0.75
      - 0.25
    - - 1.0
      - 0.0
    top_tilt_max_rad: 0.3490658503988659
    top_depth_m: 0.03
    side_yaw_max_rad: 1.0471975511965976
    side_pitch_range_rad:
    - -0.17453292519943295
    - 0.5235987755982988
    position_noise_m: 0.01
  gorm:
    num_candidates: 16
    num_proposals: 4096
    reachability_threshold: 0.65
    height_range_m:
    - 0.3
    - 0.62
    pitch_range_rad:
    - -0.4
    - 0.4
    ground_clearance_m: 0.05
    support_margin_m: 0.03
    chunk_envs: 32
  gorm_weights:
    gorm: 1.0
    action_rate_l2: -0.001
    action_acceleration_l2: -0.001
    support_collision: 0.0
  vbc_weights:
    tcp_approach_progress: 0.5
    base_heading_cosine: 0.25
    base_distance_tanh: 0.01
    stand_still_when_close: 0.25
    action_rate_l2: -0.001
    action_acceleration_l2: -0.001
    lift: 0.0
    pick_up: 0.0
    support_collision: 0.0
    approach_scale_per_m: 10.0
    base_distance_m: 0.6
    base_distance_scale_per_m: 2.0
    close_distance_m: 0.25
    still_speed_scale: 0.2
rsl_rl:
  num_steps_per_env: 24
  save_interval: 1000000000
  check_for_nan: true
  obs_groups:
    actor:
    - policy
    - depth
    critic:
    - critic
  algorithm:
    class_name: PPO
    learning_rate: 0.001
    num_learning_epochs: 5
    num_mini_batches: 4
    clip_param: 0.2
    gamma: 0.99
    lam: 0.95
    value_loss_coef: 1.0
    entropy_coef: 0.005
    max_grad_norm: 1.0
    use_clipped_value_loss: true
    schedule: adaptive
    desired_kl: 0.01
  actor:
    class_name: CNNModel
    hidden_dims: &id001
    - 128
    - 64
    activation: elu
    obs_normalization: true
    cnn_cfg:
      output_channels:
      - 8
      - 16
      - 16
      kernel_size:
      - 5
      - 3
      - 3
      stride:
      - 2
      - 2
      - 2
      activation: elu
      flatten: true
    distribution_cfg:
      class_name: GaussianDistribution
      init_std: 0.8
  critic:
    class_name: MLPModel
    hidden_dims: *id001
    activation: elu
    obs_normalization: true
