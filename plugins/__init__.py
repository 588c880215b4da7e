"""Built-in Gossamer plugins."""
