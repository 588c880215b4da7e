"""One run: the time march and the terminal-state solve."""
