# ArduCopter SITL (sim_vehicle.py -v ArduCopter): pymavlink on the SITL TCP port 5760 (or MAVProxy's UDP out).
station: ardupilot_sitl
link:
  url: tcp:127.0.0.1:5760
  autopilot: ardupilot
  backend: pymavlink
  connect_timeout_s: 90       # ArduPilot SITL needs ~35 s before the EKF uses GPS
  setpoint_rate_hz: 20
  command_timeout_s: 0.5
  link_loss_s: 1.5
  ardupilot_hold_mode: BRAKE
  max_forward_m_s: 5.0
  max_backward_m_s: 3.0
  max_lateral_m_s: 3.0
  max_vertical_m_s: 1.0
  max_yawspeed_deg_s: 60
source:
  uri: udp://127.0.0.1:5600
  pace: realtime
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
  box: null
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
  out_dir: runs/ardupilot_sitl-{time}
