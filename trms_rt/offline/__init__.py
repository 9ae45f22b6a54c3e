"""Offline tools on logs and models: identification, tuning, reports, convergence."""
