"""Files: plan.json (plan_io), the run's config.toml (config), sweep journals and result CSVs."""
