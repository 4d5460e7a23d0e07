"""sattn: Social Attention trajectory prediction for robots in crowds."""
