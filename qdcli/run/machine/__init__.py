"""This machine: core slots shared by every qd on it, and what a worker process sets up."""
