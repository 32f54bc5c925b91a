# Simulator navigation of a survey-class vehicle (fibre-optic gyro INS + calibrated DVL):
# dead-reckoning drift about 0.1 % of distance instead of the low-cost default's 1-2 %.
# Usage: infraslam simulate --config configs/sim_low_drift.yaml -o sim_ins
sim:
  navigation:
    dvl_noise_m_s: 0.002          # Nortek DVL1000 class: +-0.1 % +-0.1 cm/s
    dvl_scale_error: 0.001
    dvl_scale_sigma: 0.001
    gyro_bias_rad_s: 1.0e-7       # FOG: 0.02 deg/h
    gyro_bias_walk_rad_s2: 1.0e-8
    gyro_arw_rad_s_rthz: 1.0e-5
    heading_bias_rad: 0.0017      # 0.1 deg (gyro-compassing, no magnetic compass)
    heading_deviation_rad: [0.0, 0.0]
    heading_noise_rad: 0.0005
    heading_sigma_rad: 0.0035     # 0.2 deg
    heading_disturbance_rad: 0.0
