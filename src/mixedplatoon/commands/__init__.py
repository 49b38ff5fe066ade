"""Click commands of the mixedplatoon CLI, one module per command (registered in cli.py)."""
