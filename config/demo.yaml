# followme demo: the synthetic world, the built-in simulated autopilot (PX4 personality), the default weights.
station: demo
link:
  url: sim            # the built-in simulated autopilot
  autopilot: px4
  backend: mavsdk
  connect_timeout_s: 30
  setpoint_rate_hz: 20
  command_timeout_s: 0.5
  link_loss_s: 1.5
  max_forward_m_s: 6.0
  max_backward_m_s: 3.0
  max_lateral_m_s: 4.0  # PX4 flies ~73 % of a lateral setpoint: an orbit of 15 m at 10 deg/s needs ~3.6 m/s (docs/controller.md)
  max_vertical_m_s: 1.0
  max_yawspeed_deg_s: 60
source:
  uri: world          # frames rendered by the synthetic world from the simulated vehicle's pose
camera:
  hfov_deg: 80
  vfov_deg: 50
  width_px: 640
  height_px: 360
  mount_pitch_down_deg: 30
tracker:
  name: sgdvit
  checkpoint: null    # the shipped default weights
  precision: bf16
  # no postprocess override: the weights carry their own tracking-step values (tuned on held-back training
  # sequences; see tracker/weights/MODEL_CARD.md)
target:
  box: null           # the world knows where the target is at lock-on
  auto_follow: true
control:
  schedule: fixed_rate
  rate_hz: 20
  video_stall_hover_s: 0.3
  video_stall_hold_s: 3.0
  follow:             # flight.control.controller FollowConfig (defaults for the rest)
    distance_mode: ground_range
    follow_distance_m: 22
mission:
  takeoff: true
  takeoff_alt_m: 12
  duration_s: 60
  end_action: land
recording:
  out_dir: runs/demo-{time}
  video: true
  plots: true
sim:
  # 1x, as a camera on a vehicle: the world renders in its own process (world.render_process), so the tracker
  # keeps the loop; a machine too slow for that drops frames (counted) rather than slowing the world down.
  # auto = calibrate the largest speed-up at which this machine keeps up (bounded by the two below)
  speedup: 1.0
  max_speedup: 2.0
  min_speedup: 0.2
world:
  seed: 7
  target_kind: car
  path: loop
  target_speed_m_s: 3.0
  start_range_m: 22
  distractors: 4
