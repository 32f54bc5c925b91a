"""infraslam: sim package."""
