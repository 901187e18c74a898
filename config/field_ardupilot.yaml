# A real ArduCopter vehicle in GUIDED: companion computer on a telemetry serial port. The pilot takes off,
# the operator selects and confirms; any RC mode change is a takeover (DISENGAGED, never re-engaged).
station: field_ardupilot
link:
  url: /dev/ttyUSB0,921600
  autopilot: ardupilot
  backend: pymavlink
  connect_timeout_s: 60
  setpoint_rate_hz: 20
  command_timeout_s: 0.4
  link_loss_s: 1.0
  ardupilot_hold_mode: BRAKE   # holds position and altitude by itself; LOITER reads the throttle stick and descends without RC input (app/failsafes.py)
  max_forward_m_s: 4.0
  max_backward_m_s: 2.0
  max_lateral_m_s: 2.0
  max_vertical_m_s: 0.8
  max_yawspeed_deg_s: 45
source:
  uri: rtsp://192.168.144.25:8554/main.264   # typical gimbal-camera RTSP stream
  pace: realtime
  stall_report_s: 0.5
camera:
  hfov_deg: 81
  vfov_deg: 50
  width_px: 640
  height_px: 360
  mount_pitch_down_deg: 25
tracker:
  # NanoTrack v2 measures best on real footage today (success AUC 0.781 on the shared UAV sequences; the shipped
  # SGDViT weights 0.399, see tracker/weights/MODEL_CARD.md). It ships with the package
  # (tracker/weights/nanotrack_v2, Apache-2.0): null = that copy; name another NanoTrack folder here, with
  # --nano-model DIR or $FOLLOWME_NANO_MODEL. For SGDViT: name: sgdvit (the shipped weights) or a checkpoint.
  name: nano
  nano_model_dir: null
  precision: bf16
target:
  box: null
  auto_follow: false
control:
  schedule: fixed_rate
  rate_hz: 20
  video_stall_hover_s: 0.3
  video_stall_hold_s: 2.0
  follow: {}
mission:
  takeoff: false
  end_action: hold
recording:
  out_dir: runs/field_ardupilot-{time}
gcs: {}
