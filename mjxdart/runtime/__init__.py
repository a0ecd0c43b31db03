"""Process plumbing: the compile cache, lane chunking, CPU core counts, the process set-up of the
entry points and the matmul precision they run in."""
