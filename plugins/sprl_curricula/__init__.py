"""Built-in sprl curricula."""
