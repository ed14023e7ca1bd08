"""Records, modes and errors every layer shares; imports nothing of the project."""
