"""infraslam: frontends package."""
