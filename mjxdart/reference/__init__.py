"""Independent references for the MJX pipeline: plain C MuJoCo float64 replays (c_reference) and
the converged-physics check every reported hit passes (convergence)."""
