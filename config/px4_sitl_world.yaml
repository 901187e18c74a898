# PX4 SITL (or a hardware-in-the-loop rig) with the synthetic world as the camera: every frame is rendered from
# the link's own telemetry (position, attitude) and the camera model below, in real time. Takes off, locks on to
# the world's target, follows for mission.duration_s (or `fly --seconds`), lands; summary.json in the run folder.
# Nothing here depends on the project's simulated autopilot: the same file flies real PX4 SITL unchanged.
station: px4_sitl_world
link:
  url: udpin://0.0.0.0:14540    # where PX4 SITL sends its offboard / API link
  autopilot: px4
  backend: mavsdk
  connect_timeout_s: 60
  setpoint_rate_hz: 20
  command_timeout_s: 0.5
  link_loss_s: 1.5
  max_forward_m_s: 6.0
  max_backward_m_s: 3.0
  max_lateral_m_s: 4.0  # PX4 flies ~73 % of a lateral setpoint: an orbit of 15 m at 10 deg/s needs ~3.6 m/s (docs/controller.md)
  max_vertical_m_s: 1.0
  max_yawspeed_deg_s: 60
source:
  uri: world          # the synthetic world, rendered from telemetry
camera:
  hfov_deg: 80
  vfov_deg: 50
  width_px: 640
  height_px: 360
  mount_pitch_down_deg: 30
tracker:
  name: sgdvit
  precision: bf16
  postprocess: {window_influence: 0.6, penalty_k: 0.2, lr: 0.2}   # as the demo (tuned for the shipped weights)
target:
  box: null           # the world knows where its target is at lock-on
  auto_follow: true
control:
  schedule: fixed_rate
  rate_hz: 20
  video_stall_hover_s: 0.3
  video_stall_hold_s: 3.0
  follow:
    distance_mode: ground_range
    follow_distance_m: 22
mission:
  takeoff: true
  takeoff_alt_m: 12
  duration_s: 60
  end_action: land
  land_timeout_s: 90
recording:
  out_dir: runs/px4_sitl_world-{time}
  video: true
  plots: true
world:
  seed: 7
  target_kind: car
  path: loop
  target_speed_m_s: 3.0
  start_range_m: 22
  distractors: 4
