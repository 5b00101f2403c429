"""Where tasks run: local worker processes or Ray, and executing a plan on them."""
