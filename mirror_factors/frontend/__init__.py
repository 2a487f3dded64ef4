"""From images to observations: frames, targets seen through a mirror, tracking, picking."""
