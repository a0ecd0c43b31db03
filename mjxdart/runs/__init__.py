"""Many throws at once: board sweeps (local processes or Ray) and the throughput benchmark."""
