"""The driving simulator: an ego vehicle driving a planned route in the true world, with its sensors."""
