"""infraslam: eval package."""
