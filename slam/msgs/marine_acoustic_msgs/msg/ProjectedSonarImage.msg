# Single scan from an imaging sonar.
# The Z axis is centred in the plane of the fan ("forward"), with X up; beams lie in the
# Y-Z plane and each has an azimuth (rotation about X). Elevation is the vertical aperture.
std_msgs/Header header

PingInfo ping_info

geometry_msgs/Vector3[] beam_directions

# Centre of each range bin in metres
float32[] ranges

SonarImageData image
