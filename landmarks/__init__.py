"""infraslam: landmarks package."""
