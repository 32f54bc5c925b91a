# Simulator with every fault on: DVL bottom-lock losses, dropped / duplicated frames,
# timestamp jitter, clutter and persistent debris, and a compass heading-bias jump.
# The backend must survive this mission without crashing or corrupting its map.
# Usage: infraslam simulate --config configs/sim_faults.yaml --seed 11 -o sim11_faults
sim:
  faults:
    dvl_dropout:
      enabled: true
      windows_s: [[70.0, 15.0], [150.0, 10.0]]
    frames:
      enabled: true
      drop_probability: 0.05
      duplicate_probability: 0.03
    jitter:
      enabled: true
      sigma_s: 0.01
    clutter:
      enabled: true
      per_frame: 0.3
      objects: 3
    heading_jump:
      enabled: true
      time_s: 100.0
      jump_rad: 0.0873  # 5 degrees
