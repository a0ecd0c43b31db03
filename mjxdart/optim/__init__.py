"""The search: board -> plan (search: NLP starts, candidate rollouts, the closed loop), CMA-ES, and
hardening a plan against gripper timing (robust)."""
