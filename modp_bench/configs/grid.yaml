# The 5x5 compositional grid of MoDP (paper Section 5.2, Fig. 5). One file, loaded by modp_bench.grid.config.
# Agents a1..a5 = paper alpha1..alpha5; environments e1..e5 = paper epsilon1..epsilon5.
# Agent and environment *domains* are the blocks used by the canonical split protocol (docs/splits.md).
name: modp-5x5
control_mode: pd_ee_delta_pose   # one control mode for every cell: shared action semantics (docs/grid.md)
sim_backend: physx_cpu

agents:
  a1:
    robot_uid: fetch_a1
    base_uid: fetch
    family: fetch
    domain: fetch
    description: Fetch, stock arm joint ranges (widest variant)
    # [low, high] in radians; joints not listed keep the URDF limits. Roll joints are unbounded upstream.
    joint_limits: {}
  a2:
    robot_uid: fetch_a2
    base_uid: fetch
    family: fetch
    domain: fetch
    description: Fetch, shoulder-lift/elbow/wrist-flex narrowed one-sided (71%/84%/46% of stock range)
    # Chosen so that the limits bind in every env (a1's expert motion crosses them; an 85% symmetric narrowing
    # never did, and a2's demos were bitwise a1's) while the expert keeps >= 90% (docs/grid.md).
    joint_limits:
      shoulder_lift_joint: [-0.90, 1.05]
      elbow_flex_joint: [-2.251, 1.55]
      wrist_flex_joint: [-1.05, 0.95]
  a3:
    robot_uid: fetch_a3
    base_uid: fetch
    family: fetch
    domain: fetch
    description: Fetch, pan/elbow narrowed to 75% of stock range, shoulder-lift to 72%, wrist-flex to 46%
    # 75% of all four ranges bound only in PushCube (a3's demos were a1's elsewhere); the tighter shoulder-lift
    # top and wrist make it bind in the drawers and PlaceSphere too (docs/grid.md).
    joint_limits:
      shoulder_pan_joint: [-1.2042, 1.2042]
      shoulder_lift_joint: [-0.8786, 1.10]
      elbow_flex_joint: [-1.6883, 1.6883]
      wrist_flex_joint: [-1.10, 0.90]
  a4:
    robot_uid: xarm6_robotiq
    family: xarm6
    domain: fixed-arm
    description: UFactory xArm6 with a Robotiq 2F-85 gripper
  a5:
    robot_uid: panda
    family: panda
    domain: fixed-arm
    description: Franka Emika Panda

envs:
  e1:
    env_id: ModpDrawer-v1
    domain: drawer
    max_episode_steps: 100
    description: Drawer opening, style A (wide drawer, bar handle), cabinet facing the robot
    kwargs: {style: A, yaw_deg: 0.0}
  e2:
    env_id: ModpDrawer-v1
    domain: drawer
    max_episode_steps: 100
    description: Drawer opening, style B (small drawer, knob)
    kwargs: {style: B, yaw_deg: 0.0}
  e3:
    env_id: ModpDrawer-v1
    domain: drawer
    max_episode_steps: 100
    description: Drawer opening, style C (medium drawer, short bar), cabinet yawed 25 degrees
    kwargs: {style: C, yaw_deg: 25.0}
  e4:
    env_id: ModpPushCube-v1
    domain: tabletop
    max_episode_steps: 100
    description: PushCube-v1 (ManiSkill3), every robot placed at the table
    # Fetch reaches only x ~ -0.1 at table height from x = -1.05 (its base touches the table edge there), so for
    # Fetch-family robots the objects spawn closer: env default fetch_workspace_dx=-0.15 (docs/grid.md). Other
    # robots use the upstream spawn region. (Defaults live in the env so that split files keep their grid hash.)
    kwargs: {}
  e5:
    env_id: ModpPlaceSphere-v1
    domain: tabletop
    max_episode_steps: 100
    description: PlaceSphere-v1 (ManiSkill3), every robot placed at the table
    # Env default fetch_workspace_dx=-0.08: less than PushCube, as the sphere spawns nearer the robot and
    # fetch_a3's narrowed shoulder/elbow cannot fold in that close (docs/grid.md).
    kwargs: {}
