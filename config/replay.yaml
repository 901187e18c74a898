# followme replay: recorded footage through the whole pipeline against the simulated autopilot (open loop).
# The footage and the start box come from the command line (`followme replay VIDEO_OR_FOLDER [--box X,Y,W,H]`),
# so this file names neither: it passes `check-config` as shipped, with or without ../shared beside the clone.
station: replay
link:
  url: sim
  autopilot: px4
  backend: pymavlink
  setpoint_rate_hz: 20
  command_timeout_s: 0.5
  link_loss_s: 1.5
source:
  uri: "0"            # replaced by the VIDEO_OR_FOLDER argument
  pace: asap          # every frame is processed, as fast as the tracker goes
  fps: 10             # UAV123@10fps
camera:
  hfov_deg: 80
  vfov_deg: 50
  width_px: 1280
  height_px: 720
  mount_pitch_down_deg: 30
tracker:
  name: sgdvit
  precision: bf16
target:
  box: null           # --box, or a sequence folder's first ground-truth box
  at_time_s: 0
  auto_follow: true
control:
  schedule: per_frame
  rate_hz: 20
  follow:
    # open loop: the recorded camera does not turn with the simulated vehicle, so no yaw compensation
    latency_compensation: false
mission:
  takeoff: true
  takeoff_alt_m: 10
  end_action: hold
recording:
  out_dir: runs/replay-{time}
sim:
  speedup: 1.0
