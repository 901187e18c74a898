# A real PX4 vehicle: companion computer on TELEM2 (serial) or the vehicle's UDP port. The pilot takes off by
# hand, flies to the target, the operator selects it on the ground station and confirms; the RC mode switch
# takes over at any time (DISENGAGED, never re-engaged by the application).
station: field_px4
link:
  url: serial:///dev/ttyAMA0:921600
  autopilot: px4
  backend: mavsdk
  connect_timeout_s: 30
  setpoint_rate_hz: 20
  command_timeout_s: 0.4
  link_loss_s: 1.0
  max_forward_m_s: 4.0
  max_backward_m_s: 2.0
  max_lateral_m_s: 2.0
  max_vertical_m_s: 0.8
  max_yawspeed_deg_s: 45
source:
  uri: "0"            # first camera (V4L2); or rtsp://camera.local/stream
  pace: realtime
  stall_report_s: 0.5
  reconnect_backoff_s: 0.5
  reconnect_backoff_max_s: 5
camera:
  hfov_deg: 78
  vfov_deg: 48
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
  auto_follow: false  # the operator confirms follow
control:
  schedule: fixed_rate
  rate_hz: 20
  video_stall_hover_s: 0.3
  video_stall_hold_s: 2.0
  follow: {}
mission:
  takeoff: false      # never take off by itself in the field
  end_action: hold
recording:
  out_dir: runs/field_px4-{time}
gcs: {}
