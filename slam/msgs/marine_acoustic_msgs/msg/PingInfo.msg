# Center frequency of sonar in Hz; 0 if unavailable
float32 frequency
# Speed of sound (m/s) used to calculate ranges; 0 if unavailable
float32 sound_speed
# Sonar reported -3 dB beamwidths in radians; may be empty
float32[] tx_beamwidths
float32[] rx_beamwidths
