"""infraslam: slam package."""
