"""Who may speak for a vehicle: the swarm's credentials (credentials.py)."""
