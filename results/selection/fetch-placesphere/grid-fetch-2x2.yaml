name: modp-5x5
control_mode: pd_ee_delta_pose
sim_backend: physx_cpu
agents:
  a1:
    robot_uid: fetch_a1
    base_uid: fetch
    family: fetch
    domain: fetch
    description: Fetch, stock arm joint ranges (widest variant)
    joint_limits: {}
  a2:
    robot_uid: fetch_a2
    base_uid: fetch
    family: fetch
    domain: fetch
    description: Fetch, shoulder-lift/elbow/wrist-flex narrowed one-sided (71%/84%/46%
      of stock range)
    joint_limits:
      shoulder_lift_joint:
      - -0.9
      - 1.05
      elbow_flex_joint:
      - -2.251
      - 1.55
      wrist_flex_joint:
      - -1.05
      - 0.95
envs:
  e4:
    env_id: ModpPushCube-v1
    domain: tabletop
    max_episode_steps: 100
    description: PushCube-v1 (ManiSkill3), every robot placed at the table
    kwargs: {}
  e5:
    env_id: ModpPlaceSphere-v1
    domain: tabletop
    max_episode_steps: 100
    description: PlaceSphere-v1 (ManiSkill3), every robot placed at the table
    kwargs: {}
