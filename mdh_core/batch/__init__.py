"""Many cases at once, locally or on a Ray cluster: hashing, scheduling, sweeps, isolation."""
