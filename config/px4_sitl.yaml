# PX4 SITL (make px4_sitl gz_x500 or SIH): MAVSDK listens on the offboard port 14540.
station: px4_sitl
link:
  url: udpin://0.0.0.0:14540
  autopilot: px4
  backend: mavsdk
  connect_timeout_s: 60
  setpoint_rate_hz: 20
  command_timeout_s: 0.5
  link_loss_s: 1.5
  max_forward_m_s: 5.0
  max_backward_m_s: 3.0
  max_lateral_m_s: 4.0  # PX4 flies ~73 % of a lateral setpoint: an orbit of 15 m at 10 deg/s needs ~3.6 m/s (docs/controller.md)
  max_vertical_m_s: 1.0
  max_yawspeed_deg_s: 60
source:
  uri: udp://127.0.0.1:5600   # the simulator's camera stream (or a file/folder to replay into SITL)
  pace: realtime
  stall_report_s: 1.0
camera:
  hfov_deg: 80
  vfov_deg: 50
  width_px: 640
  height_px: 360
  mount_pitch_down_deg: 30
tracker:
  name: sgdvit
  precision: bf16
target:
  box: null           # select from the ground station
  auto_follow: false
control:
  schedule: fixed_rate
  rate_hz: 20
  follow: {}
mission:
  takeoff: true
  takeoff_alt_m: 10
  end_action: hold
recording:
  out_dir: runs/px4_sitl-{time}
